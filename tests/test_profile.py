"""Bus profiles (abs_common.profile): classic is what the nodes always sent; fd-secoc
checks kind, then SecOC, then E2E, and a frame that fails SecOC changes no receive
state. The rig over fd-secoc on the virtual and loopback transports equals the
classic run; on vcan0 (MTU 72, the CI guest) too."""

from __future__ import annotations

import argparse
import json
import os
import stat

import can
import pytest

from abs_common.bus import vcan_ready
from abs_common.codec import default_codec
from abs_common.errors import ConfigError
from abs_common.health import FrameStatus
from abs_common.keyfile import KEY_FILE_ENV, KeySet, read_key_file, write_key_file
from abs_common.profile import (FRESHNESS_PERSIST_EVERY, ClassicProfile, ProfileSettings, SecOCProfile,
                                SecuredHealth, add_profile_arguments, build_profile, check_fd_interface, fd_layout,
                                profile_settings)
from abs_hil.keys import dbc_key_ids, log_key_path, verify_log
from abs_hil.rig import open_transport, run_on_bus

from test_rig import METRIC_KEYS, SHORT

CODEC = default_codec()
KEYS = KeySet.generate(dbc_key_ids())
WINDOW = fd_layout().secured["PlantSensors"].window
READING = {"wheel_speed": 120.0, "chamber_pressure": 4e6, "vehicle_speed": 38.0}


def sensors(counter: int, **values: float) -> bytes:
    return CODEC.encode("PlantSensors", {**READING, **values}, counter % 16)


def pair(keys: KeySet = KEYS) -> tuple[SecOCProfile, SecuredHealth]:
    """A sender's profile and a receiver's checks (its own profile) for PlantSensors."""
    receiver = SecOCProfile(CODEC, keys)
    return SecOCProfile(CODEC, keys), receiver.receive_health(("PlantSensors",), step=1e-3)


def state(health: SecuredHealth) -> tuple:
    """Everything a frame may change on receipt (the error counters apart)."""
    return (dict(health.last_counter), dict(health.last_valid), dict(health.profile.accepted),
            dict(health._resync), {k: id(v) for k, v in health.latest.items()})


# --------------------------------------------------------------------------- classic

def test_classic_frames_are_the_codecs_byte_for_byte():
    classic = build_profile(ProfileSettings(), CODEC)
    assert isinstance(classic, ClassicProfile) and classic.restarted() is classic
    for name, data in (("PlantSensors", sensors(3)), ("EcuStatus1", bytes(8))):
        got, want = classic.frame(name, data), CODEC.can_message(name, data)
        assert (got.arbitration_id, bytes(got.data), got.is_fd, got.bitrate_switch, got.is_extended_id) == \
            (want.arbitration_id, bytes(want.data), want.is_fd, want.bitrate_switch, want.is_extended_id)
    assert type(classic.receive_health(("PlantSensors",))).__name__ == "ReceiveHealth"


# --------------------------------------------------------------------------- fd-secoc frames

def test_fd_frames_carry_the_classic_payload_then_freshness_and_mac():
    sender, health = pair()
    for counter in range(1, 4):
        payload = sensors(counter)
        msg = sender.frame("PlantSensors", payload)
        assert msg.is_fd and msg.bitrate_switch and not msg.is_extended_id and msg.dlc == 12
        assert bytes(msg.data[:8]) == payload and msg.data[8] == counter
        status, decoded = health.accept(msg, counter * 1e-3)
        assert status is FrameStatus.FRESH
        assert decoded.values == CODEC.decode(0x100, payload).values
    unsecured = sender.frame("EcuStatus1", bytes(8))
    assert unsecured.is_fd and unsecured.bitrate_switch and bytes(unsecured.data) == bytes(8)
    assert health.summary()["secoc_failures"] == 0 and health.profile.accepted["PlantSensors"] == 3


def test_a_replayed_frame_changes_no_receive_state_and_the_genuine_sender_goes_on():
    """The issue's point: under E2E alone a replayed sequence can take the counter over;
    here the replay fails SecOC first and leaves the E2E counter, the freshness value,
    the age and the resynchronisation candidate as they were."""
    sender, health = pair()
    frames = [sender.frame("PlantSensors", sensors(c)) for c in range(1, 21)]
    for i, msg in enumerate(frames[:16]):
        assert health.accept(msg, i * 1e-3)[0] is FrameStatus.FRESH
    before = state(health)
    for i, old in enumerate(frames[:16]):                        # the recorded 16-frame sequence, replayed
        assert health.accept(old, 0.1 + i * 1e-3) == (FrameStatus.SECOC_FAILED, None)
    assert state(health) == before
    assert health.errors["secoc_failed"] == 16 and health.e2e_errors == 0
    assert health.errors_by_message["PlantSensors"]["secoc_failed"] == 16
    for i, msg in enumerate(frames[16:]):                        # the genuine sender, undisturbed
        assert health.accept(msg, 0.2 + i * 1e-3)[0] is FrameStatus.FRESH
    assert health.errors["skipped_counter"] == 0 and health.errors["out_of_order_counter"] == 0
    assert health.frames[0x100] == 36


def test_a_bad_mac_changes_nothing_a_good_mac_commits_before_e2e():
    sender, health = pair()
    assert health.accept(sender.frame("PlantSensors", sensors(1)), 0.0)[0] is FrameStatus.FRESH
    before = state(health)
    msg = sender.frame("PlantSensors", sensors(2))
    forged = bytearray(msg.data)
    forged[10] ^= 0x01
    assert health.accept(can.Message(arbitration_id=0x100, data=forged, is_fd=True, bitrate_switch=True,
                                     is_extended_id=False),
                         1e-3)[0] is FrameStatus.SECOC_FAILED
    assert state(health) == before
    # An authentic frame with a bad CRC (the sender's E2E fault): SecOC accepts it, E2E refuses it.
    payload = bytearray(sensors(3))
    payload[0] ^= 0xFF
    assert health.accept(sender.frame("PlantSensors", bytes(payload)), 2e-3)[0] is FrameStatus.BAD_CRC
    assert health.profile.accepted["PlantSensors"] == 3 and health.last_counter["PlantSensors"] == 1


def test_the_kind_is_checked_first_then_the_length():
    sender, health = pair()
    good = sender.frame("PlantSensors", sensors(1))
    classic = can.Message(arbitration_id=0x100, data=sensors(1), is_extended_id=False)
    no_brs = can.Message(arbitration_id=0x100, data=good.data, is_fd=True, bitrate_switch=False, is_extended_id=False)
    extended = can.Message(arbitration_id=0x100, data=good.data, is_fd=True, bitrate_switch=True, is_extended_id=True)
    short = can.Message(arbitration_id=0x100, data=good.data[:8], is_fd=True, bitrate_switch=True,
                        is_extended_id=False)
    for msg in (classic, no_brs, extended):
        assert health.accept(msg, 0.0) == (FrameStatus.UNKNOWN, None)
    assert health.accept(short, 0.0) == (FrameStatus.WRONG_LENGTH, None)
    assert health.errors["unknown_id"] == 3 and health.errors["wrong_length"] == 1
    assert health.profile.accepted["PlantSensors"] == 0 and health.errors["secoc_failed"] == 0
    assert health.accept(good, 0.0)[0] is FrameStatus.FRESH


def test_a_lockstep_resend_is_a_new_transmission_the_e2e_layer_calls_repeated():
    sender, health = pair()
    payload = sensors(5)
    assert health.accept(sender.frame("PlantSensors", payload), 0.0)[0] is FrameStatus.FRESH
    resend = sender.frame("PlantSensors", payload)                # the plant asking again
    assert resend.data[8] == 2 and bytes(resend.data[:8]) == payload
    assert health.accept(resend, 0.1)[0] is FrameStatus.REPEATED
    assert health.accept(resend, 0.1)[0] is FrameStatus.SECOC_FAILED      # that very frame again: a replay


def test_a_frame_not_for_this_node_is_not_verified_and_commits_nothing():
    ecu_side = SecOCProfile(CODEC, KEYS).receive_health(("PlantSensors", "SlipTarget"))
    rogue = SecOCProfile(CODEC, KeySet.generate(dbc_key_ids())).frame("ValveCommand", bytes(5))
    status, _ = ecu_side.accept(rogue, 0.0)
    assert status is FrameStatus.NOT_FOR_US and ecu_side.profile.accepted["ValveCommand"] == 0


# --------------------------------------------------------------------------- reset and window

def test_a_restarted_sender_resumes_inside_the_window_and_never_reuses_a_value():
    sender, health = pair()
    sent = [sender.frame("PlantSensors", sensors(c)) for c in range(1, 101)]
    for i, msg in enumerate(sent):
        health.accept(msg, i * 1e-3)
    rebooted = sender.restarted()                                # RAM lost; the store kept 64
    assert rebooted.sent["PlantSensors"] == 64 + FRESHNESS_PERSIST_EVERY
    msg = rebooted.frame("PlantSensors", sensors(101))
    assert health.accept(msg, 0.2)[0] is FrameStatus.FRESH and health.profile.accepted["PlantSensors"] == 129
    assert all(health.accept(old, 0.3)[0] is FrameStatus.SECOC_FAILED for old in sent)


def test_a_restarted_receiver_resumes_from_its_store():
    sender, health = pair()
    for c in range(1, 151):
        health.accept(sender.frame("PlantSensors", sensors(c)), c * 1e-3)
    rebooted = health.profile.restarted().receive_health(("PlantSensors",))
    assert rebooted.profile.accepted["PlantSensors"] == 128
    for c in range(151, 251):                                    # sent while the receiver was down
        sender.frame("PlantSensors", sensors(c))
    assert rebooted.accept(sender.frame("PlantSensors", sensors(251)), 0.3)[0] is FrameStatus.FRESH


def test_a_freshness_jump_beyond_the_window_is_refused_for_good_inside_it_accepted():
    sender, health = pair()
    health.accept(sender.frame("PlantSensors", sensors(1)), 0.0)
    sender.advance("PlantSensors", WINDOW - 1)                  # the next frame lands on the window's edge
    assert health.accept(sender.frame("PlantSensors", sensors(2)), 1e-3)[0] is FrameStatus.FRESH
    sender.advance("PlantSensors", WINDOW)                      # one beyond
    refused = [health.accept(sender.frame("PlantSensors", sensors(c)), c * 1e-3)[0] for c in range(3, 40)]
    assert set(refused) == {FrameStatus.SECOC_FAILED}           # no frame of the new sequence verifies


def test_a_key_update_that_reached_the_sender_only_is_refused():
    sender, health = pair()
    health.accept(sender.frame("PlantSensors", sensors(1)), 0.0)
    sender.install_key(fd_layout().secured["PlantSensors"].key_id, bytes(16))
    assert health.accept(sender.frame("PlantSensors", sensors(2)), 1e-3)[0] is FrameStatus.SECOC_FAILED
    assert health.accept(sender.frame("ValveCommand", bytes(5)), 1e-3)[0] is FrameStatus.NOT_FOR_US


# --------------------------------------------------------------------------- settings

def _parse(*argv: str) -> argparse.Namespace:
    from abs_common.bus import add_bus_arguments

    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    add_profile_arguments(parser)
    return parser.parse_args(argv)


def test_profile_settings_from_flags_and_the_environment(tmp_path):
    path = write_key_file(tmp_path / "keys.toml", KEYS)
    ns = _parse("--profile", "fd-secoc", "--key-file", str(path), "-i", "virtual")
    settings = profile_settings(ns, environ={})
    assert settings.name == "fd-secoc" and settings.keys.keys == KEYS.keys and ns.fd is True
    from_env = profile_settings(_parse("--profile", "fd-secoc"), environ={KEY_FILE_ENV: str(path)})
    assert from_env.keys.keys == KEYS.keys
    assert profile_settings(_parse(), environ={KEY_FILE_ENV: str(path)}) == ProfileSettings()
    with pytest.raises(ConfigError, match="--key-file: expected a key file for --profile fd-secoc"):
        profile_settings(_parse("--profile", "fd-secoc"), environ={})
    with pytest.raises(ConfigError, match="no key file with --profile classic"):
        profile_settings(_parse("--key-file", str(path)), environ={})
    os.chmod(path, 0o640)
    with pytest.raises(ConfigError, match=r"\$ABS_HIL_KEY_FILE: expected a key file only its owner can read"):
        profile_settings(_parse("--profile", "fd-secoc"), environ={KEY_FILE_ENV: str(path)})


def test_the_node_configs_take_the_profile_through_their_one_path(tmp_path):
    from ecu.config import ecu_config
    from plant_sim.settings import plant_node_config

    path = write_key_file(tmp_path / "keys.toml", KEYS)
    ecu = ecu_config({"profile": {"name": "fd-secoc", "key_file": str(path)}})
    plant = plant_node_config({"profile": ProfileSettings("fd-secoc", KEYS)})
    assert ecu.profile.keys.keys == plant.profile.keys.keys == KEYS.keys
    with pytest.raises(ConfigError, match="key set for --profile fd-secoc"):
        ecu_config({"profile": "fd-secoc"})
    with pytest.raises(ConfigError, match="a key for SlipTarget"):
        plant_node_config({"profile": ProfileSettings("fd-secoc", KeySet({1: bytes(16), 2: bytes(16)}))})


def test_a_vcan_without_the_fd_mtu_is_refused_before_the_run(tmp_path):
    (tmp_path / "vcan0").mkdir()
    (tmp_path / "vcan0" / "mtu").write_text("16\n")
    with pytest.raises(ConfigError, match="ip link set vcan0 mtu 72"):
        check_fd_interface("vcan0", sysfs=tmp_path)
    (tmp_path / "vcan0" / "mtu").write_text("72\n")
    check_fd_interface("vcan0", sysfs=tmp_path)


# --------------------------------------------------------------------------- the rig

class FdRigContract:
    """The short scenario in lockstep over fd-secoc equals the classic run bit for bit,
    with no SecOC failure; its log verifies with the key set kept beside it."""

    kind: str

    @pytest.fixture
    def transport(self):
        with open_transport(prefer=self.kind) as t:
            yield t

    def test_fd_secoc_lockstep_equals_classic_and_its_log_verifies(self, transport, tmp_path):
        classic = run_on_bus(SHORT, transport=transport, clock="lockstep")
        log = tmp_path / "run.blf"
        secured = run_on_bus(SHORT, transport=transport, clock="lockstep", log_path=log, profile="fd-secoc")
        for key in METRIC_KEYS:
            assert secured.metrics.as_dict()[key] == classic.metrics.as_dict()[key], key
        assert secured.trace["slip"].tolist() == classic.trace["slip"].tolist()
        summary = secured.as_dict()
        assert summary["secoc_failures"] == 0 and summary["e2e_errors"] == 0 and summary["profile"] == "fd-secoc"
        # The same frames, but for the lockstep plant's re-sends (a loaded machine or an emulated
        # guest is slow to answer): each re-send repeats a sensor frame and the hint, and the ECU
        # answers a re-send unless the original's answer came first, so its commands lie between
        # one per step and one per frame received, plus the base-braking command it ends with.
        for run in (secured, classic):
            resends = run.plant.get("resends", 0)
            run.frames_net = {k: v - (resends if k in ("PlantSensors", "SlipTarget") else 0)
                              for k, v in run.frames.items() if k != "ValveCommand"}
            assert run.frames_net["PlantSensors"] <= run.frames["ValveCommand"] <= run.frames["PlantSensors"] + 1
        assert secured.frames_net == classic.frames_net
        assert summary["bus_load_percent"] <= 50.0 < classic.bus_load_percent
        kept = log_key_path(log)
        assert summary["key_file"] == str(kept) and stat.S_IMODE(kept.stat().st_mode) == 0o600
        checked = verify_log(log, read_key_file(kept))
        assert checked["failed"] == 0 and checked["wrong_kind"] == 0
        assert checked["messages"]["PlantSensors"]["verified"] == summary["frames"]["PlantSensors"]
        other = verify_log(log, KeySet.generate(dbc_key_ids()))           # another run's keys
        assert other["verified"] == 0 and other["failed"] == checked["verified"]


class TestFdVirtual(FdRigContract):
    kind = "virtual"


@pytest.mark.slow
class TestFdRemote(FdRigContract):
    kind = "remote"


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_ready("vcan0"), reason="no SocketCAN vcan0 here (runs inside the CI guest)")
class TestFdSocketcan(FdRigContract):
    kind = "socketcan"


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_ready("vcan0"), reason="no SocketCAN vcan0 here (runs inside the CI guest)")
def test_vcan0_carries_the_secured_fd_frames_as_they_are():
    check_fd_interface("vcan0")                      # the guest gives vcan0 MTU 72
    sender = SecOCProfile(CODEC, KEYS)
    health = SecOCProfile(CODEC, KEYS).receive_health(("PlantSensors",))
    with can.Bus(interface="socketcan", channel="vcan0", fd=True) as tx, \
            can.Bus(interface="socketcan", channel="vcan0", fd=True) as rx:
        for c in range(1, 6):
            tx.send(sender.frame("PlantSensors", sensors(c)))
            msg = rx.recv(2.0)
            assert msg is not None and msg.is_fd and msg.bitrate_switch and msg.dlc == 12
            assert health.accept(msg, c * 1e-3)[0] is FrameStatus.FRESH


def test_the_run_hands_its_children_a_path_not_a_key(tmp_path):
    """The key set of a run: a 0600 file in the run's folder, its path in the children's
    environment; the key is in neither the arguments nor the environment."""
    from abs_hil.keys import session_keys

    keys = session_keys(tmp_path, log_path=tmp_path / "x.blf")
    assert keys.env == {KEY_FILE_ENV: str(keys.path)}
    assert stat.S_IMODE(keys.path.stat().st_mode) == 0o600 and keys.kept == tmp_path / "x.blf.keys.toml"
    texts = [key.hex() for key in keys.keys.keys.values()]
    assert not any(t in json.dumps(keys.env) for t in texts)
    assert read_key_file(keys.kept).keys == keys.keys.keys


@pytest.mark.slow
@pytest.mark.parametrize("peer", ["echo", "plant"])
def test_abs_hil_timing_runs_on_fd_secoc(peer):
    """``abs-hil timing --profile fd-secoc``: both processes on the profile, keys handed over
    by path; every sensor frame verifies and round trips are paired."""
    from abs_hil.timing.runner import measure

    with open_transport(prefer="remote") as transport:
        report = measure(transport.config, rate=200.0, seconds=1.0, trigger="frame", peer=peer,
                         lock_memory=False, freeze_gc=False, profile="fd-secoc")
    assert report["settings"]["profile"] == "fd-secoc"
    assert report["ecu_node"]["secoc_failures"] == 0 and report["ecu_node"]["errors"]["unknown_id"] == 0
    assert report["round_trip_us"]["n"] > 0


def test_a_bad_key_file_is_one_line_and_exit_2_before_any_work(tmp_path, capsys):
    from abs_hil.cli import main as cli_main

    path = write_key_file(tmp_path / "keys.toml", KEYS)
    os.chmod(path, 0o644)
    for argv in (["run", SHORT, "--profile", "fd-secoc", "--key-file", str(path), "--transport", "virtual"],
                 ["run", SHORT, "--key-file", str(path), "--transport", "virtual"],
                 ["faults", SHORT, "--profile", "fd-secoc", "--key-file", str(path)]):
        assert cli_main(argv) == 2
        out, err = capsys.readouterr()
        assert out == "" and len(err.strip().splitlines()) == 1 and "--key-file" in err
