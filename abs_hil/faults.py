"""``abs-hil faults SCENARIO``: a fault campaign on the rig's two nodes.

Each case runs the unchanged :class:`~ecu.node.EcuNode` and
:class:`~plant_sim.node.PlantNode` on python-can virtual buses of one channel,
with a logger node writing every frame, stepped on a **simulated clock**: each
step the plant publishes, the ECU reacts to what arrived (the frame trigger:
``EcuNode.poll``/``idle``), the plant takes the newest valid command or
de-energises its valves once the command is older than its DBC timeout. This is
the realtime protocol with all timeouts in simulated time, hence deterministic,
faster than real time and bounded (no waiting for answers that a fault swallowed,
which a lockstep plant would do). Without faults it takes the same steps as the
lockstep run and ``abs-hil sim --quantise``.

Faults sit at the bus boundary (:mod:`abs_common.faultinject`): a wrapper on
the sending node's bus (loss, bursts, delay, jitter, duplicates, bad CRCs, a
frozen counter, stuck/stepped/noisy/out-of-range sensor values), an injector
node (a flood of unknown IDs, a rogue sender of valve commands with the ECU's
ID), or the campaign itself (the ECU killed and restarted, the plant process
restarted while the hydraulics carry on).

For each case: detected (the first change of any receive counter, fault flag,
mode or timeout after the first injected fault), the detection time, the ECU's
worst mode and last DTC, slip MAE, stopping distance, wheel-lock time, whether
the vehicle stopped, and frames lost between the bus and the log; ``--profile
fd-secoc`` runs it on the CAN FD profile with SecOC, ``--attacks`` runs the attack
campaign instead (:mod:`abs_hil.attacks`), whose rows also count the attacker's
frames a node acted on (``applied_forged_frames``, in every row).

``--sensors production`` (or a production scenario): the cases on PlantSensors act on
ProductionSensors, the sensor frame the plant then sends. The wheel-speed faults are made
in edge terms (stuck: the edges stop while the wheel turns; a step: the edge stream of a
wheel that much faster; noise: edge-time jitter of three times the tone wheel's own
tooth-pitch error), a chamber_pressure fault acts on brake_pressure; the cases that alter
a PlantSensors signal the production frame lacks (vehicle_speed) or cannot carry out of
range are skipped, each with its reason, as the accelerometer case is on the ideal bus.
After a lead-in (``[brake] onset_s``) every window moves by it, so a case acts at the same
time after the brake onset.

The sensor cases (stuck, step, noise, pressure, accelerometer) are caught by the ECU's
plausibility checks (``ecu.plausibility``, docs/plausibility.md): ``dtc_time_s`` is the
time from the fault's onset to the ECU's DTC; their targets are their own detection limits
(stuck 50 ms, step 3 ms, noise 20 ms; pressure and accelerometer 100 ms), the reaction a
latched FAILSAFE (base braking, so a lock is allowed).
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from collections.abc import Callable

import can

from abs_common.bus import open_bus
from abs_common.codec import default_codec
from abs_common.faultinject import BUS_KINDS, Fault, FaultyBus, InjectorNode
from abs_common.keyfile import KeySet
from abs_common.profile import CLASSIC, ProfileSettings, add_profile_arguments, profile_settings
from abs_common.wire import AbsMode, Dtc, PlantMode
from plant_sim.scenario import add_sensors_argument

from .attacks import Attack, AttackerNode, CampaignWire, attack_cases, faulty_bus, forger
from .metrics import stop_metrics
from .report import format_value

_SIGNAL_KINDS = ("stuck", "offset", "noise", "out_of_range")

_ECU_SENDS = ("ValveCommand", "EcuStatus1", "EcuStatus2")
_ALL_FRAMES = ("PlantSensors", "SlipTarget", "PlantTruth", "PlantStatus", *_ECU_SENDS)


@dataclass(frozen=True, slots=True)
class Case:
    """A named fault case: bus faults and/or ``kill_ecu``/``restart_plant`` = (from, to) s;
    ``attacks``: the attack campaign's attackers and misbehaving nodes (:mod:`abs_hil.attacks`)."""

    name: str
    description: str
    faults: tuple[Fault, ...] = ()
    kill_ecu: tuple[float, float] | None = None
    restart_plant: tuple[float, float] | None = None
    forces_base_braking: bool = False       # the expected reaction is base braking (wheel lock allowed)
    attacks: tuple[Attack, ...] = ()
    detection_limit: float | None = None    # s from the onset to the detection (None: 3 cycles of the frame)


def default_cases() -> list[Case]:
    """The campaign, simplest first. Windows start at 1.0 s (snow, ABS active)."""
    ws = "wheel_speed"
    return [
        Case("loss_1pct", "1 % random loss of PlantSensors, 1–5 s", (Fault("drop", 1.0, 5.0, probability=0.01),)),
        Case("loss_10pct", "10 % random loss of PlantSensors, 1–5 s", (Fault("drop", 1.0, 5.0, probability=0.10),)),
        Case("burst_20ms", "every PlantSensors frame lost for 20 ms", (Fault("drop", 1.0, 1.02),),
             forces_base_braking=True),
        Case("burst_200ms", "every PlantSensors frame lost for 200 ms", (Fault("drop", 1.0, 1.2),),
             forces_base_braking=True),
        Case("bad_crc_10pct", "10 % of PlantSensors with a corrupted CRC, 1–3 s",
             (Fault("bad_crc", 1.0, 3.0, probability=0.10),)),
        Case("bad_crc_burst_50ms", "every PlantSensors CRC corrupted for 50 ms", (Fault("bad_crc", 1.0, 1.05),),
             forces_base_braking=True),
        Case("frozen_counter_100ms", "PlantSensors alive counter frozen for 100 ms",
             (Fault("frozen_counter", 1.0, 1.1),), forces_base_braking=True),
        Case("stuck_wheel_speed_200ms", "wheel_speed stuck at its value for 200 ms (E2E valid)",
             (Fault("stuck", 1.0, 1.2, signal=ws),), forces_base_braking=True, detection_limit=0.05),
        Case("unknown_id_flood", "5 frames of unknown IDs per ms, 1–3 s", (Fault("flood", 1.0, 3.0, rate=5),)),
        Case("command_loss_10pct", "10 % random loss of ValveCommand, 1–5 s",
             (Fault("drop", 1.0, 5.0, target="ValveCommand", probability=0.10),)),
        Case("command_burst_50ms", "every ValveCommand lost for 50 ms",
             (Fault("drop", 1.0, 1.05, target="ValveCommand"),),
             forces_base_braking=True),
        Case("delay_5ms", "PlantSensors delayed by 5 ms, 1–3 s", (Fault("delay", 1.0, 3.0, delay=0.005),),
             forces_base_braking=True),
        Case("jitter_2ms", "PlantSensors delayed by U(0, 2 ms) (reordering), 1–3 s",
             (Fault("delay", 1.0, 3.0, jitter=0.002),)),
        Case("duplicate", "every PlantSensors frame sent twice, 1–3 s", (Fault("duplicate", 1.0, 3.0),)),
        Case("sensor_step_+10rad/s", "wheel_speed + 10 rad/s, 1–1.5 s (E2E valid)",
             (Fault("offset", 1.0, 1.5, signal=ws, amount=10.0),), forces_base_braking=True, detection_limit=0.003),
        Case("sensor_noise_1rad/s", "wheel_speed + N(0, 1 rad/s), 1–3 s (E2E valid)",
             (Fault("noise", 1.0, 3.0, signal=ws, sigma=1.0),), forces_base_braking=True, detection_limit=0.02),
        Case("stuck_pressure_200ms", "chamber_pressure stuck at its value for 200 ms (E2E valid)",
             (Fault("stuck", 1.0, 1.2, signal="chamber_pressure"),), forces_base_braking=True, detection_limit=0.1),
        Case("pressure_offset_-3MPa", "chamber_pressure − 3 MPa (a lost zero), 1–1.5 s (E2E valid)",
             (Fault("offset", 1.0, 1.5, signal="chamber_pressure", amount=-3e6),), forces_base_braking=True,
             detection_limit=0.1),
        Case("stuck_accelerometer_200ms", "longitudinal_acceleration stuck at its value for 200 ms (E2E valid; "
             "production preset)", (Fault("stuck", 1.0, 1.2, target="ProductionSensors",
                                          signal="longitudinal_acceleration"),), forces_base_braking=True,
             detection_limit=0.1),
        Case("out_of_range_50ms", "vehicle_speed beyond the DBC max for 50 ms (CRC valid)",
             (Fault("out_of_range", 1.0, 1.05, signal="vehicle_speed"),), forces_base_braking=True),
        Case("slip_target_loss", "every SlipTarget frame lost, 1–3 s", (Fault("drop", 1.0, 3.0, target="SlipTarget"),)),
        Case("rogue_valve_commands", "a rogue node sends ValveCommand (no brake) with the ECU's ID, 1–1.2 s",
             (Fault("rogue_valves", 1.0, 1.2),)),
        Case("replay_flood_sender_silent", "PlantSensors silent for 200 ms; its last frame replayed 50 times a "
             "step in its place", (Fault("drop", 1.0, 1.2), Fault("replay", 1.0, 1.2, rate=50)),
             forces_base_braking=True),
        Case("replay_flood_beside_sender", "the newest PlantSensors frame replayed back to back (50 a step) "
             "beside the genuine sender, 1–3 s", (Fault("replay", 1.0, 3.0, rate=50),)),
        Case("replay_paced_beside_sender", "the newest PlantSensors frame replayed at ten times its rate "
             "beside the genuine sender, 1–3 s", (Fault("replay", 1.0, 3.0, rate=10),)),
        Case("transport_loss_500ms", "the bus carries nothing for 500 ms (every frame of every node lost)",
             tuple(Fault("drop", 1.0, 1.5, target=name) for name in _ALL_FRAMES), forces_base_braking=True),
        Case("ecu_dead", "the ECU process killed at 1.0 s (no safe command) and not restarted",
             kill_ecu=(1.0, math.inf), forces_base_braking=True),
        Case("ecu_kill_restart", "the ECU killed at 1.0 s (no safe command) and restarted at 1.1 s",
             kill_ecu=(1.0, 1.1), forces_base_braking=True),
        Case("plant_restart", "the plant process down 1.0–1.05 s (valves de-energised), counters from 0",
             restart_plant=(1.0, 1.05), forces_base_braking=True),
    ]


def case_for(case: Case, scenario: Any) -> tuple[Case, str | None]:
    """``case`` on ``scenario``'s sensor frame and stop clock: PlantSensors targets become the
    preset's sensor frame, every window moves by the brake onset; (case, None), or (case, the
    reason it is skipped) when it alters a PlantSensors signal the preset's frame does not have."""
    from dataclasses import replace

    sensor = default_codec().sensor_frame(scenario.sensor_preset)
    if sensor != "PlantSensors":
        translated = []
        for f in case.faults:
            if f.target == "PlantSensors" and f.kind in _SIGNAL_KINDS:
                edge = _in_edge_terms(f, scenario)
                if edge is None:
                    why = (f"every raw value of {sensor}'s fields is in its range" if f.kind == "out_of_range"
                           else f"no {f.signal} on the {scenario.sensor_preset} bus")
                    return case, f"{f.kind} on PlantSensors.{f.signal}: {why}"
                translated.append(edge)
            else:
                translated.append(f)
        if tuple(translated) != case.faults:
            words = [_EDGE_WORDS[f.kind] for f in translated if f.kind in _EDGE_WORDS]
            case = replace(case, faults=tuple(translated),
                           description=case.description + (f"; in edge terms: {'; '.join(words)}" if words else ""))
    else:
        for f in case.faults:
            if f.target != "PlantSensors" and f.kind in _SIGNAL_KINDS and f.signal == "longitudinal_acceleration":
                return case, f"{f.kind} on {f.target}.{f.signal}: no accelerometer on the ideal bus"
    onset = scenario.plant.brake_onset
    if sensor == "PlantSensors" and onset == 0.0:
        return case, None

    def target(name: str) -> str:
        return sensor if name == "PlantSensors" else name

    faults = tuple(replace(f, start=f.start + onset, end=f.end + onset, target=target(f.target)) for f in case.faults)
    attacks = tuple(replace(a, start=a.start + onset, end=a.end + onset, record_from=a.record_from + onset,
                            target=target(a.target)) for a in case.attacks)
    kill = None if case.kill_ecu is None else (case.kill_ecu[0] + onset, case.kill_ecu[1] + onset)
    restart = None if case.restart_plant is None else (case.restart_plant[0] + onset, case.restart_plant[1] + onset)
    return replace(case, faults=faults, attacks=attacks, kill_ecu=kill, restart_plant=restart), None


_EDGE_WORDS = {"edge_stop": "the edges stop while the wheel turns",
               "edge_rate": "the edge rate of a wheel faster by the amount",
               "edge_jitter": "edge-time jitter of three times the tooth-pitch error"}


def _in_edge_terms(fault: Fault, scenario: Any) -> Fault | None:
    """A PlantSensors signal fault as the production preset's sensors would show it: on
    wheel_speed in edge terms (stuck: the edges stop; offset: the edge rate of a wheel
    ``amount`` rad/s faster; noise: edge-time jitter of three times the tone wheel's own
    tooth-pitch error), on chamber_pressure the same fault on brake_pressure; None for
    the rest (no such signal, or every raw value in range)."""
    from dataclasses import replace

    sensors = scenario.plant.sensors
    target = "ProductionSensors"
    if fault.signal == "wheel_speed":
        if fault.kind == "stuck":
            return replace(fault, kind="edge_stop", target=target, signal="wheel_edge_count")
        if fault.kind == "offset":
            return replace(fault, kind="edge_rate", target=target, signal="wheel_edge_count",
                           teeth=sensors.wheel_teeth)
        if fault.kind == "noise":
            return replace(fault, kind="edge_jitter", target=target, signal="wheel_edge_count",
                           amount=3.0 * sensors.tooth_pitch_error, sigma=0.0)
    if fault.signal == "chamber_pressure" and fault.kind in ("stuck", "offset", "noise"):
        return replace(fault, target=target, signal="brake_pressure")
    return None


def skipped_row(case: Case, reason: str) -> dict[str, Any]:
    """The row of a case that does not apply to the scenario's sensors."""
    nan = math.nan
    return {"name": case.name, "description": case.description, "skipped": reason, "applies": False,
            "detected": None, "detection_time_s": None, "mode": "—", "modes_seen": [], "dtc": "—",
            "plant_reaction": "—", "detection_limit_s": None, "dtc_time_s": None, "slip_mae": nan,
            "stop_distance_m": nan,
            "wheel_lock_s": nan, "longest_lock_s": nan, "vehicle_stopped": None, "lost_frames": 0,
            "unlogged_frames": 0, "forces_base_braking": case.forces_base_braking, "applied_forged_frames": 0,
            "secoc_failures": 0, "meets_targets": None}


_MODE_RANK = {AbsMode.PASSIVE: 0, AbsMode.ACTIVE: 0, AbsMode.DEGRADED: 1, AbsMode.FAILSAFE: 2}


def _signature(ecu: Any, plant: Any) -> tuple:
    """What a monitor on the bus would see change when a fault is detected."""
    return (int(ecu.fault_flags), int(ecu.mode is AbsMode.DEGRADED or ecu.mode is AbsMode.FAILSAFE), int(ecu.dtc),
            sum(ecu.health.errors.values()), plant.fault_flags, sum(plant.health.errors.values()),
            plant.valve_timeouts, plant.mode is PlantMode.VALVES_DEENERGISED)


def run_case(scenario_name: str, case: Case | None, *, dt: float = 1e-3, controller: str = "ndo",
             gains: str = "tuned", log_dir: str | Path | None = None, profile: str = "classic",
             keys: KeySet | None = None, sensors: str | None = None) -> dict[str, Any]:
    """Run one case (``None``: the fault-free baseline) on ``profile`` (fd-secoc: with
    ``keys``, or a fresh key set) with the sensor preset ``sensors`` (None: the scenario's);
    returns its row (``skipped_row`` for a case the preset's frame cannot carry)."""
    from ecu.config import build_core, ecu_config
    from ecu.node import EcuNode
    from plant_sim.node import PlantNode
    from plant_sim.scenario import load_scenario
    from plant_sim.settings import plant_node_config

    scenario = load_scenario(scenario_name).with_sensors(sensors)
    if case is not None:
        case, reason = case_for(case, scenario)
        if reason is not None:
            return skipped_row(case, reason)
    codec = default_codec()
    faults = case.faults if case else ()
    channel = f"abs-hil-faults-{uuid.uuid4().hex[:8]}-bus"   # no trailing digits: BLF takes them as a channel number
    bus_config = {"interface": "virtual", "channel": channel}
    now_box = [0.0]

    def clock() -> float:
        return now_box[0]

    ecu_targets = [f for f in faults if f.target in _ECU_SENDS]
    plant_targets = [f for f in faults if f.target not in _ECU_SENDS]

    if profile == "fd-secoc" and keys is None:
        from .keys import dbc_key_ids

        keys = KeySet.generate(dbc_key_ids(codec))
    settings = ProfileSettings(profile, keys) if profile != "classic" else CLASSIC
    campaign = CampaignWire(codec, profile, case.attacks if case else ())
    ecu_cfg = ecu_config({"dt": dt, "clock": "realtime", "stop_speed": scenario.stop_speed,
                          "delay": scenario.plant.delay, "controller": controller, "gains": gains,
                          "profile": settings, "sensors": scenario.sensor_preset,
                          "wheel_teeth": scenario.plant.sensors.wheel_teeth})
    ecus: list[EcuNode] = []

    def new_ecu() -> EcuNode:
        holder: list[EcuNode] = []
        bus: can.BusABC = campaign.tap(open_bus(bus_config), "ecu", lambda: holder[0].health)
        if ecu_targets:
            bus = faulty_bus(bus, ecu_targets, clock, codec=codec, profile=profile,
                             node_profile=lambda: holder[0].profile)
        # A restarted ECU keeps its freshness store (its non-volatile memory).
        node = EcuNode(bus, ecu_cfg, core=build_core(ecu_cfg), codec=codec, clock=clock,
                       profile=ecus[-1].profile.restarted() if ecus else None)
        holder.append(node)
        return node

    log_bus = open_bus(bus_config)
    tmp = None
    if log_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="abs-hil-faults-")
        log_dir = tmp.name
    log_path = Path(log_dir) / f"{case.name if case else 'baseline'}.blf".replace("/", "_").replace("+", "p")
    writer = can.Logger(str(log_path))
    logged = 0
    plant_bus = faulty_bus(campaign.tap(open_bus(bus_config), "plant", lambda: plant.health), plant_targets, clock,
                           codec=codec, profile=profile, node_profile=lambda: plant.profile)
    injector = InjectorNode(campaign.tap(open_bus(bus_config), "injector"), faults, codec=codec,
                            frame=forger(codec, profile))
    attacker = AttackerNode(campaign.tap(open_bus(bus_config), "attacker"), case.attacks if case else (), codec,
                            forger(codec, profile, seed=2))
    ecu = new_ecu()
    ecus.append(ecu)
    plant = PlantNode(plant_bus, scenario, plant_node_config({"dt": dt, "clock": "realtime", "profile": settings}),
                      codec=codec, clock=clock)
    max_steps = scenario.max_steps(dt)
    reading = plant.plant.reading()
    ecu_alive = True
    plant_down = False
    worst = AbsMode.ACTIVE
    modes_seen: set[str] = set()
    last_dtc = Dtc.NONE
    onset_signature = None
    detected_at: float | None = None
    first_event: float | None = None
    dtc_at: float | None = None
    onset_dtc = Dtc.NONE
    started = time.perf_counter()

    def drain_log() -> None:
        nonlocal logged
        while (msg := log_bus.recv(0.0)) is not None:
            writer(msg)
            logged += 1

    def respond() -> None:
        now = now_box[0]
        plant_bus.pump(now)
        for bus in (ecu.bus,):
            if isinstance(bus, FaultyBus):
                bus.pump(now)
        if ecu_alive:
            while (msg := ecu.bus.recv(0.0)) is not None:
                ecu.poll(msg, now)
            ecu.idle(now)
        injector.emit(now, plant.sensor_counter)     # after the ECU: a rogue command is the newest
        attacker.emit(now)
        drain_log()

    try:
        for step in range(max_steps):
            now = step * dt
            now_box[0] = now
            if plant.plant.vehicle_speed < scenario.stop_speed:
                break
            if case and case.kill_ecu:
                if ecu_alive and case.kill_ecu[0] <= now < case.kill_ecu[1]:
                    ecu.bus.shutdown()           # SIGKILL: no safe command, the frames in its queue are gone
                    ecu_alive = False
                elif not ecu_alive and now >= case.kill_ecu[1]:
                    ecu = new_ecu()
                    ecus.append(ecu)
                    ecu_alive = True
            if case and case.restart_plant:
                if case.restart_plant[0] <= now < case.restart_plant[1]:
                    plant_down = True
                elif plant_down:
                    plant_down = False
                    plant.restart_shell()
            campaign.misbehave(now, ecu, plant)
            if plant_down:
                reading = plant.hold_deenergised(reading)
                if ecu_alive:
                    ecu.idle(now)
                drain_log()
            else:
                reading = plant.realtime_step(step, reading, now, respond)
            campaign.observe(now, ecu, plant)
            # Detection and reaction.
            events = [s.first_event for s in (plant_bus.stats, injector.stats, attacker.stats)
                      if s.first_event is not None] + ([campaign.onset] if campaign.onset is not None else [])
            if isinstance(ecu.bus, FaultyBus) and ecu.bus.stats.first_event is not None:
                events.append(ecu.bus.stats.first_event)
            if case and case.kill_ecu and now >= case.kill_ecu[0]:
                events.append(case.kill_ecu[0])
            if case and case.restart_plant and now >= case.restart_plant[0]:
                events.append(case.restart_plant[0])
            if events and first_event is None:
                first_event = min(events)
                onset_dtc = ecu.dtc if ecu_alive else Dtc.NONE
                onset_signature = _signature(ecu, plant) if not (case and (case.kill_ecu or case.restart_plant)) \
                    else None
            if first_event is not None:
                if detected_at is None:
                    sig = _signature(ecu, plant)
                    if onset_signature is None:
                        onset_signature = _FAULT_FREE_SIGNATURE
                    if sig != onset_signature:
                        detected_at = now
                if ecu_alive and dtc_at is None and ecu.dtc != onset_dtc:
                    dtc_at = now
                if ecu_alive:
                    if _MODE_RANK[ecu.mode] > _MODE_RANK[worst]:
                        worst = ecu.mode
                    modes_seen.add(ecu.mode.name)
                    if ecu.dtc:
                        last_dtc = ecu.dtc
    finally:
        wall = time.perf_counter() - started
        drain_log()
        writer.stop()
        for node in ecus:
            try:
                node.bus.shutdown()
            except Exception:
                pass
        plant_bus.shutdown()
        injector.shutdown()
        attacker.shutdown()
        log_bus.shutdown()
    read_back = sum(1 for _ in can.LogReader(str(log_path)))
    # Frames one node sent that the other never received (the injected losses), and frames
    # that crossed the bus but are missing from the log.
    received_by_ecu: dict[str, int] = {}
    for node in ecus:
        for name, count in node.health.summary()["frames"].items():
            received_by_ecu[name] = received_by_ecu.get(name, 0) + count
    received_by_plant = dict(plant.health.summary()["frames"])
    for name, count in [*injector.sent.items(), *attacker.sent.items()]:   # not the genuine traffic
        received_by_ecu[name] = received_by_ecu.get(name, 0) - count
        received_by_plant[name] = received_by_plant.get(name, 0) - count
    lost = sum(max(count - received_by_ecu.get(name, 0), 0) for name, count in plant.sent.items())
    for node in ecus:
        for name, count in node.summary()["sent"].items():
            lost += max(count - received_by_plant.get(name, 0), 0)
    if tmp is not None:
        tmp.cleanup()
    trace = plant.trace()
    truth = plant.plant.truth()
    metrics = stop_metrics(trace["time"], trace["slip"], trace["slip_target"], trace["vehicle_speed"],
                           trace["distance"], dt=dt, stop_speed=scenario.stop_speed,
                           surface_changes=scenario.surface_change_times, final_time=truth.time,
                           final_distance=truth.distance, final_speed=truth.vehicle_speed, wall_time_s=wall)
    stats = [plant_bus.stats, injector.stats, attacker.stats] + [n.bus.stats for n in ecus
                                                                 if isinstance(n.bus, FaultyBus)]
    row: dict[str, Any] = {
        "name": case.name if case else "baseline",
        "description": case.description if case else "no fault",
        "detected": detected_at is not None if case else None,
        "detection_time_s": (detected_at - first_event) if detected_at is not None and first_event is not None
        else None,
        "mode": worst.name if case else "ACTIVE",
        "modes_seen": sorted(modes_seen),
        "dtc": last_dtc.name.lower(),
        "plant_reaction": ("valves de-energised" if plant.valve_timeouts else "none")
        + (f", {sum(plant.health.errors.values())} receive errors" if sum(plant.health.errors.values()) else ""),
        "detection_limit_s": case.detection_limit if case and case.detection_limit is not None
        else 3 * _cycle_of(case),
        "dtc_time_s": (dtc_at - first_event) if dtc_at is not None and first_event is not None else None,
        "plausibility_check": next((n.core.plausibility.check for n in ecus if n.core.plausibility is not None
                                    and n.core.plausibility.check), ""),
        "plausibility_at_s": next((n.core.plausibility.confirmed_at for n in ecus if n.core.plausibility is not None
                                   and n.core.plausibility.check), None),
        "slip_mae": metrics.slip_mae,
        "stop_distance_m": metrics.stop_distance_m,
        "wheel_lock_s": metrics.wheel_lock_s,
        "longest_lock_s": metrics.longest_lock_s,
        "vehicle_stopped": metrics.vehicle_stopped,
        "lost_frames": lost,
        "unlogged_frames": logged - read_back,
        "logged_frames": read_back,
        "forces_base_braking": case.forces_base_braking if case else False,
        "injected": {k: sum(getattr(s, k) for s in stats)
                     for k in ("dropped", "delayed", "duplicated", "corrupted", "altered", "injected")},
        "ecu": {"mode": ecu.mode.name, "dtc": int(ecu.dtc), "fault_flags": int(ecu.fault_flags),
                "errors": dict(ecu.health.errors), "exceptions": sum(n.exceptions for n in ecus)},
        "plant": {"valve_timeouts": plant.valve_timeouts, "fault_flags": plant.fault_flags,
                  "errors": dict(plant.health.errors), "exceptions": plant.exceptions},
        "steps": metrics.steps,
        "wall_time_s": wall,
        **campaign.row(ecus, plant, case),
    }
    return row


def _cycle_of(case: Case | None) -> float:
    """The cycle time of the message a case disturbs, the fastest of them if several (its
    timeout detects the fault first); PlantSensors for node kills and restarts."""
    codec = default_codec()
    names = [f.target for f in case.faults if f.kind in BUS_KINDS] if case else []
    return min((codec.cycle_time(n) for n in names), default=codec.cycle_time("PlantSensors"))


_FAULT_FREE_SIGNATURE = (0, 0, 0, 0, 0, 0, 0, False)
"""The signature of a freshly started node pair: no errors."""


def run_campaign(scenario: str, cases: list[Case] | None = None, *, dt: float = 1e-3,
                 progress: Callable[[dict[str, Any]], None] | None = None, **kw: Any) -> dict[str, Any]:
    cases = default_cases() if cases is None else cases
    baseline = run_case(scenario, None, dt=dt, **kw)
    if progress:
        progress(baseline)
    rows = []
    for case in cases:
        row = run_case(scenario, case, dt=dt, **kw)
        if row.get("skipped"):
            rows.append(row)
            if progress:
                progress(row)
            continue
        row["slip_mae_vs_baseline"] = row["slip_mae"] - baseline["slip_mae"]
        a, b = row["stop_distance_m"], baseline["stop_distance_m"]
        row["stop_distance_vs_baseline_m"] = a - b if a == a and b == b else None
        row["stop_distance_vs_baseline_pct"] = 100.0 * (a - b) / b if a == a and b == b and b else None
        row["meets_targets"] = _meets_targets(row)
        rows.append(row)
        if progress:
            progress(row)
    return {"scenario": scenario, "dt": dt, "clock": "simulated (realtime protocol, deterministic)",
            "profile": kw.get("profile", "classic"), "sensors": kw.get("sensors"), "baseline": baseline,
            "cases": rows}


def _meets_targets(row: dict[str, Any]) -> bool | None:
    """Stopped, detected within three cycle times (if detectable), no lock > 50 ms
    unless the fault forces base braking, zero lost logged frames. An attacker: no forged
    frame acted on and a stop within 1 % of the baseline's. A misconfigured genuine node:
    its receiver DEGRADED within three cycles and FAILSAFE by 20 ms. None: the case does
    not apply to the profile (a key or freshness fault under classic)."""
    if row.get("applies") is False:
        return None
    ok = row["vehicle_stopped"] and row["unlogged_frames"] == 0
    if not row["forces_base_braking"]:
        ok = ok and row["longest_lock_s"] <= 0.05
    if row.get("attacker"):
        pct = row.get("stop_distance_vs_baseline_pct")
        ok = ok and row["applied_forged_frames"] == 0 and pct is not None and abs(pct) <= 1.0
    elif row.get("receiver_degraded_after_s") is not None or row.get("receiver_failsafe_after_s") is not None:
        degraded, failsafe = row["receiver_degraded_after_s"], row["receiver_failsafe_after_s"]
        ok = ok and degraded is not None and degraded <= row["detection_limit_s"] + 1e-9 \
            and failsafe is not None and failsafe <= 0.02 + 1e-9
    return bool(ok and row["detected"] and (row["detection_time_s"] or 0.0) <= row["detection_limit_s"] + 1e-9)


def markdown(result: dict[str, Any]) -> str:
    base = result["baseline"]
    lines = [f"Fault campaign, scenario {result['scenario']}, profile {result.get('profile', 'classic')}, "
             f"dt = {result['dt'] * 1e3:g} ms, "
             f"{result['clock']}. Baseline: slip MAE {base['slip_mae']:.5f}, "
             f"stop {format_value(base['stop_distance_m'])} m, "
             f"lock {base['wheel_lock_s']:.3f} s.", "",
             "| case | detected | detection ms | DTC ms | ECU mode | DTC | plant | slip MAE | stop m (Δ) | "
             "lock s (longest) | stopped | lost / unlogged frames | forged frames applied | SecOC failures | targets |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["cases"]:
        if r.get("skipped"):
            lines.append(f"| {r['name']} | skipped: {r['skipped']} |" + " |" * 13 + " n/a |")
            continue
        det = "—" if r["detection_time_s"] is None else f"{r['detection_time_s'] * 1e3:.0f}"
        dtc_ms = "—" if r.get("dtc_time_s") is None else f"{r['dtc_time_s'] * 1e3:.0f}"
        delta = r.get("stop_distance_vs_baseline_m")
        delta_text = "—" if delta is None else f"{delta:+.2f}"
        lines.append(f"| {r['name']} | {format_value(r['detected'])} | {det} | {dtc_ms} | {r['mode']} | {r['dtc']} | "
                     f"{r['plant_reaction']} | "
                     f"{r['slip_mae']:.5f} | {format_value(r['stop_distance_m'], 5)} ({delta_text}) | "
                     f"{r['wheel_lock_s']:.3f} ({r['longest_lock_s']:.3f}) | {format_value(r['vehicle_stopped'])} | "
                     f"{r['lost_frames']} / {r['unlogged_frames']} | {r.get('applied_forged_frames', 0)} | "
                     f"{r.get('secoc_failures', 0)} | "
                     f"{'n/a' if r['meets_targets'] is None else 'met' if r['meets_targets'] else 'NOT met'} |")
    return "\n".join(lines) + "\n"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("faults", help="run a fault-injection campaign on the rig's nodes",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", help="a scenario TOML file, or the name of a shipped one (paper, …)")
    p.add_argument("--dt", type=float, default=1e-3, help="step, s (default 0.001)")
    p.add_argument("--controller", default="ndo", help="controller (default ndo)")
    p.add_argument("--gains", default="tuned", help="NDO gain preset: tuned (default) or paper")
    p.add_argument("--case", action="append", metavar="NAME", help="run only this case (repeatable)")
    p.add_argument("--json", metavar="FILE", help="write the cases and the baseline as JSON")
    p.add_argument("--markdown", metavar="FILE", help="write the campaign table as Markdown")
    p.add_argument("--log-dir", metavar="DIR", help="keep each case's BLF log here")
    p.add_argument("--attacks", action="store_true",
                   help="run the attack campaign (rogue senders, replays, freshness and key faults) instead")
    add_profile_arguments(p)
    add_sensors_argument(p)
    p.add_argument("-v", "--verbose", action="store_true", help="show the nodes' warnings (timeouts, FAILSAFE)")
    p.set_defaults(func=_cmd_faults)


def _cmd_faults(args: argparse.Namespace) -> int:
    import logging

    from .report import format_value, write_json

    if not args.verbose:
        logging.getLogger("abs_hil").setLevel(logging.ERROR)
    cases = attack_cases() if args.attacks else default_cases()
    keys = profile_settings(args).keys if args.profile == "fd-secoc" and args.key_file else None
    if args.case:
        known = {c.name: c for c in default_cases() + attack_cases()}
        unknown = [n for n in args.case if n not in known]
        if unknown:
            raise SystemExit(f"abs-hil faults: --case: expected one of {', '.join(known)}, but got {unknown}")
        cases = [known[n] for n in args.case]
    if args.log_dir:
        Path(args.log_dir).mkdir(parents=True, exist_ok=True)

    def progress(row: dict[str, Any]) -> None:
        if row.get("skipped"):
            print(f"  {row['name']:<26} skipped: {row['skipped']}", flush=True)
            return
        det = "—" if row["detection_time_s"] is None else f"{row['detection_time_s'] * 1e3:.0f} ms"
        dtc_ms = "—" if row.get("dtc_time_s") is None else f"{row['dtc_time_s'] * 1e3:.0f} ms"
        print(f"  {row['name']:<26} detected {format_value(row['detected']):<4} {det:>6}  DTC after {dtc_ms:>6}  "
              f"mode {row['mode']:<9} "
              f"dtc {row['dtc']:<20} slip_mae {row['slip_mae']:.5f}  "
              f"stop {format_value(row['stop_distance_m'], 5):>7} m  "
              f"lock {row['wheel_lock_s']:.3f} s  stopped {format_value(row['vehicle_stopped'])}  "
              f"lost {row['lost_frames']} unlogged {row['unlogged_frames']}"
              f"  forged applied {row['applied_forged_frames']}  secoc {row['secoc_failures']}",
              flush=True)

    print(f"abs-hil faults: {args.scenario}, {len(cases)} cases, profile {args.profile}"
          + (f", sensors {args.sensors}" if args.sensors else ""), flush=True)
    result = run_campaign(args.scenario, cases, dt=args.dt, controller=args.controller, gains=args.gains,
                          log_dir=args.log_dir, progress=progress, profile=args.profile, keys=keys,
                          sensors=args.sensors)
    if args.json:
        write_json(args.json, result)
    if args.markdown:
        Path(args.markdown).write_text(markdown(result))
    return 0
