"""Arbitrary frames into every receive path: nothing escapes as an exception, every frame is counted."""

from __future__ import annotations

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from abs_common.codec import CodecError, default_codec
from abs_common.health import FrameStatus, ReceiveHealth
from ecu.node import EcuConfig, EcuNode
from plant_sim.node import PlantNode, PlantNodeConfig
from plant_sim.scenario import load_scenario

CODEC = default_codec()          # the strategies below need it at import, before fixtures exist
KNOWN = sorted(CODEC.frame_ids.values())


@st.composite
def frames(draw):
    """Any ID (known ones often), any length 0–8, any bytes, any flag combination."""
    extended = draw(st.booleans())
    if draw(st.booleans()):
        frame_id = draw(st.sampled_from(KNOWN))
    else:
        frame_id = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    if draw(st.booleans()) and frame_id in KNOWN:
        name = CODEC.name_of(frame_id)
        length = CODEC.message(name).length            # right length: reaches the CRC/range checks
    else:
        length = draw(st.integers(0, 8))
    data = draw(st.binary(min_size=length, max_size=length))
    remote = draw(st.booleans()) and draw(st.booleans())
    error = draw(st.booleans()) and draw(st.booleans())
    return can.Message(arbitration_id=frame_id, data=b"" if remote else data, dlc=length,
                       is_extended_id=extended, is_remote_frame=remote, is_error_frame=error, check=False)


@st.composite
def well_formed(draw):
    """Valid E2E frames with any in-range values and any counter: they reach the control step."""
    name = draw(st.sampled_from(["PlantSensors", "SlipTarget", "ValveCommand"]))
    values = {}
    for signal in CODEC.signals(name):
        lo, hi = CODEC.signal_range(name, signal)
        values[signal] = draw(st.floats(lo, hi, allow_nan=False))
        if name == "ValveCommand" and signal in ("ecu_mode", "sensor_counter_echo"):
            values[signal] = int(values[signal])
    if name == "SlipTarget":
        values["surface"] = int(values["surface"])
    counter = draw(st.integers(0, 15))
    return CODEC.can_message(name, CODEC.encode(name, values, counter))


def any_frames():
    return st.lists(st.one_of(frames(), well_formed()), min_size=1, max_size=30)


@pytest.mark.slow
@given(msg=frames())
@settings(max_examples=400, deadline=None)
def test_codec_decode_message_raises_only_codec_errors(msg):
    try:
        decoded = CODEC.decode_message(msg)
    except CodecError:
        return
    assert decoded.name in CODEC.frame_ids
    assert isinstance(decoded.in_range, bool)


@pytest.mark.slow
@given(msgs=st.lists(frames(), min_size=1, max_size=30))
@settings(max_examples=200, deadline=None)
def test_receive_health_counts_every_frame(msgs):
    health = ReceiveHealth(CODEC, ("PlantSensors", "SlipTarget"))
    for i, msg in enumerate(msgs):
        status, _ = health.accept(msg, i * 1e-3)
        assert isinstance(status, FrameStatus)
    assert sum(health.frames.values()) == len(msgs)
    summary = health.summary()
    assert sum(summary["frames"].values()) == len(msgs)


@pytest.fixture(scope="module")
def ecu_and_peer(new_channel, short_scenario_path):
    channel = new_channel("fuzz")
    peer = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    ecu = EcuNode(can.Bus(interface="virtual", channel=channel, ignore_config=True), EcuConfig())
    plant = PlantNode(can.Bus(interface="virtual", channel=channel, ignore_config=True),
                      load_scenario(short_scenario_path), PlantNodeConfig(clock="realtime"))
    yield ecu, plant, peer
    ecu.close()
    plant.close()
    peer.shutdown()


@pytest.mark.slow
@given(msgs=any_frames())
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_ecu_read_step_and_frame_trigger_never_raise(ecu_and_peer, msgs):
    ecu, _, _ = ecu_and_peer
    before = sum(ecu.health.frames.values())
    exceptions = ecu.exceptions
    for i, msg in enumerate(msgs):
        now = 10.0 + i * 1e-3
        ecu.handle(msg, now)          # the read step alone
        ecu.poll(msg, now + 5e-4)     # the frame trigger's whole reaction (may step and send)
        ecu.idle(now + 6e-4)
    assert sum(ecu.health.frames.values()) == before + 2 * len(msgs)
    assert ecu.exceptions == exceptions      # nothing even reached the loop boundary's catch


@pytest.mark.slow
@given(msgs=any_frames())
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_plant_read_step_never_raises(ecu_and_peer, msgs):
    _, plant, _ = ecu_and_peer
    before = sum(plant.health.frames.values())
    for i, msg in enumerate(msgs):
        plant.receive(msg, i * 1e-3)
        plant.applied_command(i * 1e-3)
    assert sum(plant.health.frames.values()) == before + len(msgs)
    assert 0.0 <= plant.command.inlet_duty <= 1.0 and 0.0 <= plant.command.outlet_duty <= 1.0
