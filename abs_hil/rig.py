"""The rig: the ECU and the plant as two processes on one CAN bus, and a logger.

Transport, in this order unless -i/-c (or python-can's configuration) names one:

1. ``socketcan`` on vcan0, when it exists and is up (real SocketCAN);
2. ``remote``: python-can-remote, a server on 127.0.0.1 with a python-can virtual
   bus inside, and each process a client of it (two real processes on any machine);
3. ``virtual``: python-can's in-process virtual bus, both loops as threads of
   this process (last resort; say so in the output).

Every frame goes to a log through python-can's writers (BLF, ASC or candump
.log by the file's extension), read back afterwards for the statistics and the plot.

The parent owns its children: the transport server, the ECU and the plant run in
one process group of their own (a terminal's Ctrl-C reaches the parent, which
stops them in order), each asks the kernel to be sent SIGTERM if the parent dies,
and the parent watches them: a child or the transport that dies ends the run with
``RunFailed`` (one line naming the process), every child is stopped within a
bounded time on every exit path, the log is closed with its header and the
temporary folder removed. Frame accounting: ``lost_frames``, frames one node sent
that the other never received; ``unlogged_frames``, frames sent that are missing
from the log.
"""

from __future__ import annotations

import contextlib
import math
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from abs_common.bus import SupervisedBus, open_bus, vcan_ready
from abs_common.busload import worst_case_bits
from abs_common.codec import FrameKind, default_codec
from abs_common.errors import AbsHilError, BusFault, ConfigError, PeerMissing, RunFailed
from abs_common.process import PARENT_ENV, stop_process
from abs_common.profile import check_fd_interface, fd_bus_config, fd_layout

from .keys import session_keys
from .metrics import StopMetrics, stop_metrics

log = logging.getLogger("abs_hil.rig")


@dataclass
class Transport:
    """How the processes reach the bus: ``config`` for ``can.Bus`` in this process,
    ``args`` for the children's python-can flags."""

    kind: str
    description: str
    config: dict[str, Any]
    args: list[str]
    in_process: bool = False
    bitrate: float = 500_000.0
    server: subprocess.Popen[str] | None = None


def _args_from_config(config: dict[str, Any]) -> list[str]:
    args: list[str] = []
    for key, flag in (("interface", "-i"), ("channel", "-c"), ("bitrate", "-b")):
        if config.get(key) is not None:
            args += [flag, str(config[key])]
    return args


def configured_bus() -> dict[str, Any]:
    """What python-can's own configuration (environment, config files) names, if anything."""
    try:
        config = can.util.load_config()
    except Exception:   # a broken config file must not stop the embedded default
        return {}
    return {k: config[k] for k in ("interface", "channel", "bitrate") if config.get(k) is not None}


@contextlib.contextmanager
def open_transport(explicit: dict[str, Any] | None = None, *, prefer: str | None = None) -> Iterator[Transport]:
    """Choose and, for ``remote``, start the transport; stop what was started on exit.

    ``explicit``: bus settings given on the command line. ``prefer``: force one of
    socketcan, remote, virtual (tests use it).
    """
    explicit = {k: v for k, v in (explicit or {}).items() if v is not None}
    if not explicit and prefer is None:
        explicit = configured_bus()
    if explicit and prefer is None:
        check_explicit_bus(explicit)
        bitrate = float(explicit.get("bitrate") or 500_000)
        yield Transport("explicit", f"{explicit.get('interface', '?')} {explicit.get('channel', '')}".strip(),
                        explicit, _args_from_config(explicit), bitrate=bitrate)
        return
    if prefer in (None, "socketcan") and vcan_ready("vcan0"):
        config = {"interface": "socketcan", "channel": "vcan0"}
        yield Transport("socketcan", "SocketCAN vcan0", config, _args_from_config(config))
        return
    if prefer == "socketcan":
        raise BusFault("vcan0 is not available (no SocketCAN here, or vcan0 is down)")
    if prefer in (None, "remote"):
        with _remote_server() as (url, proc):
            if url is not None:
                config = {"interface": "remote", "channel": url}
                yield Transport("remote", f"python-can-remote on {url} (virtual bus inside)", config,
                                _args_from_config(config), server=proc)
                return
        if prefer == "remote":
            raise BusFault("python-can-remote server did not start")
    # A name that ends in letters: python-can's BLF writer reads a trailing number as a channel index.
    channel = f"abs-hil-{uuid.uuid4().hex[:8]}-bus"
    yield Transport("virtual", "python-can virtual bus, both loops in this process",
                    {"interface": "virtual", "channel": channel}, [], in_process=True)


JOINING_INTERFACES = "socketcan (vcan0 or a real interface), remote (python-can-remote), or a CAN adapter"


def check_explicit_bus(config: dict[str, Any]) -> None:
    """Bus settings that cannot join the rig's two processes are refused before the run.

    Raises:
        ConfigError: ``-i virtual`` (python-can's virtual bus lives inside one process),
            ``-i remote`` without ``-c`` (the server's URL), a bitrate ≤ 0.
    """
    interface = config.get("interface")
    if interface == "virtual":
        raise ConfigError("-i", f"an interface two processes can share: {JOINING_INTERFACES}; python-can's "
                          "virtual bus lives inside one process (use --transport virtual for the rig's threads)",
                          interface)
    if interface == "remote" and not config.get("channel"):
        raise ConfigError("-c", "the python-can-remote server's URL with -i remote (ws://HOST:PORT/)")
    bitrate = config.get("bitrate")
    if bitrate is not None and not (isinstance(bitrate, (int, float)) and bitrate > 0):
        raise ConfigError("-b", "a positive bitrate in bit/s", bitrate)


@contextlib.contextmanager
def _remote_server() -> Iterator[tuple[str | None, subprocess.Popen[str]]]:
    with tempfile.TemporaryFile(mode="w+") as errors:
        proc = subprocess.Popen([sys.executable, "-m", "abs_hil.remote_server", "--port", "0"],
                                stdout=subprocess.PIPE, stderr=errors, text=True, process_group=0,
                                env={**os.environ, PARENT_ENV: str(os.getpid())})
        url = None
        try:
            line = proc.stdout.readline() if proc.stdout else ""
            if line.startswith("port "):
                url = f"ws://127.0.0.1:{int(line.split()[1])}/"
            else:
                errors.seek(0)
                log.warning("python-can-remote server did not start: %s", errors.read()[-500:])
            yield url, proc
        finally:
            stop_process(proc, 5.0)


class FrameCounter(can.Listener):
    """Counts frames per ID and worst-case bits, for the measured bus load: ``bits`` at the
    nominal bit rate, ``data_bits`` in the data phase of CAN FD frames with bit rate switch;
    a receive error (the transport died) is kept in ``error`` for the parent's watch loop."""

    def __init__(self) -> None:
        self.frames: dict[int, int] = {}
        self.bits = 0
        self.data_bits = 0
        self.first: float | None = None
        self.last: float | None = None
        self.error: Exception | None = None

    def on_error(self, exc: Exception) -> None:
        if self.error is None:
            self.error = exc

    def wait_quiet(self, quiet: float, *, limit: float) -> None:
        """Wait until no frame has arrived for ``quiet`` s (at most ``limit`` s): the
        notifier's thread has drained the bus, so stopping it loses no frame of the run
        (under emulation it can lag the nodes by tens of frames)."""
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline:
            last = self.last if self.last is not None else -math.inf
            if time.monotonic() - last >= quiet:
                return
            time.sleep(quiet / 4)

    def on_message_received(self, msg: can.Message) -> None:
        self.frames[msg.arbitration_id] = self.frames.get(msg.arbitration_id, 0) + 1
        bits = worst_case_bits(msg.dlc, FrameKind(msg.is_extended_id, msg.is_fd, msg.is_fd and msg.bitrate_switch))
        self.bits += bits.nominal
        self.data_bits += bits.data
        now = time.monotonic()
        if self.first is None:
            self.first = now
        self.last = now


@dataclass
class RigResult:
    """What a run on the bus measured. ``completed`` False: ``reason`` says why (one
    line); ``metrics`` and ``trace`` then cover what the plant recorded until then
    (None if it recorded nothing)."""

    metrics: StopMetrics | None
    transport: Transport
    clock: str
    trace: dict[str, np.ndarray]
    ecu: dict[str, Any]
    plant: dict[str, Any]
    frames: dict[str, int]
    bus_load_percent: float
    log_path: Path | None
    wall_time_s: float
    completed: bool = True
    reason: str | None = None
    lost_frames: int = 0
    unlogged_frames: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        e2e = self.ecu.get("e2e_errors", 0) + self.plant.get("e2e_errors", 0)
        return {
            "completed": self.completed,
            "reason": self.reason,
            **(self.metrics.as_dict() if self.metrics is not None else {}),
            "transport": self.transport.kind,
            "transport_description": self.transport.description,
            "clock": self.clock,
            "frames": self.frames,
            "lost_frames": self.lost_frames,
            "unlogged_frames": self.unlogged_frames,
            "e2e_errors": e2e,
            "secoc_failures": self.ecu.get("secoc_failures", 0) + self.plant.get("secoc_failures", 0),
            "deadline_misses": self.ecu.get("missed_deadlines", 0) + self.plant.get("missed_deadlines", 0),
            "bus_load_percent": self.bus_load_percent,
            "ecu": self.ecu,
            "plant": self.plant,
            **self.extra,
        }


def _frames_by_name(frames: dict[int, int]) -> dict[str, int]:
    codec = default_codec()
    out = {}
    for frame_id, count in sorted(frames.items()):
        try:
            out[codec.name_of(frame_id)] = count
        except AbsHilError:
            out[f"0x{frame_id:03X}"] = count
    return out


def _metrics_from_trace(path: Path, wall: float) -> tuple[StopMetrics, dict[str, np.ndarray]]:
    with np.load(path) as data:
        trace = {k: data[k] for k in data.files}
    final_time, final_distance, final_speed = (float(x) for x in trace["final"])
    metrics = stop_metrics(trace["time"], trace["slip"], trace["slip_target"], trace["vehicle_speed"],
                           trace["distance"], dt=float(trace["dt"]), stop_speed=float(trace["stop_speed"]),
                           surface_changes=tuple(float(x) for x in trace["surface_changes"]),
                           final_time=final_time, final_distance=final_distance, final_speed=final_speed,
                           wall_time_s=wall)
    return metrics, trace


def frame_accounting(ecu: dict[str, Any], plant: dict[str, Any], logged: int | None) -> tuple[int, int | None]:
    """(lost_frames, unlogged_frames) from the nodes' summaries (``sent`` per message
    during the run, ``sent_on_close`` the ECU's safe command on the way out, ``frames``
    received per message) and the number of frames in the log."""
    lost = 0
    for sender, receiver in ((ecu, plant), (plant, ecu)):
        received = receiver.get("frames", {})
        for name, count in sender.get("sent", {}).items():
            lost += max(count - received.get(name, 0), 0)
    if logged is None:
        return lost, None
    sent = sum(sum(node.get(key, {}).values()) for node in (ecu, plant) for key in ("sent", "sent_on_close"))
    return lost, max(sent - logged, 0)


def _signal_text(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def run_on_bus(scenario: str, *, transport: Transport, clock: str = "lockstep", dt: float = 1e-3,
               controller: str = "ndo", gains: str = "tuned", trigger: str = "frame", slip_target: str = "hint",
               log_path: str | Path | None = None, timeout: float = 1800.0, peer_timeout: float = 120.0,
               ecu_extra: Sequence[str] = (), plant_extra: Sequence[str] = (),
               stop: threading.Event | None = None, profile: str = "classic",
               key_file: str | Path | None = None, sensors: str | None = None) -> RigResult:
    """Run ``scenario`` with the ECU and the plant on ``transport``; returns the metrics
    (from the plant's per-step trace) and the bus statistics.

    ``peer_timeout``: how long the plant waits for an ECU answer before giving up; a
    lockstep run has no real-time requirement, so it is long (an emulated CI guest
    on a loaded machine can take tens of ms a step). ``stop``: set it (a signal
    handler does) to end the run early; the run then fails as interrupted.
    ``profile``: the bus profile (``abs_common.profile``); fd-secoc runs with a fresh key
    set (or ``key_file``'s), handed to the children as ``abs_hil.keys`` says and kept
    beside the log. ``sensors``: the sensor preset, overriding the scenario's (``--sensors``);
    the ECU is told the effective preset and the tone wheel's teeth.

    Raises:
        RunFailed: the run started but did not complete (a process or the transport
            died, the plant's peer did not answer, ``timeout``, ``stop``); its
            ``result`` holds what was measured and its ``reason`` one line.
        BusFault: the log bus cannot be opened.
    """
    from plant_sim.scenario import load_scenario, resolve

    scenario_path = str(resolve(scenario))
    scen = load_scenario(scenario_path).with_sensors(sensors)
    delay = scen.plant.delay
    stop = stop if stop is not None else threading.Event()
    secure = profile == "fd-secoc"
    if profile not in ("classic", "fd-secoc"):
        raise ConfigError("--profile", "one of classic, fd-secoc", profile)
    if secure and transport.config.get("interface") == "socketcan" and transport.config.get("channel"):
        check_fd_interface(str(transport.config["channel"]))
    with tempfile.TemporaryDirectory(prefix="abs-hil-") as tmp:
        work = Path(tmp)
        keys = session_keys(work, key_file=key_file, log_path=log_path) if secure else None
        profile_args = ["--profile", profile] if secure else []
        ecu_args = [*transport.args, *profile_args, "--clock", clock, "--trigger", trigger, "--dt", repr(dt),
                    "--controller", controller, "--gains", gains, "--slip-target", slip_target,
                    "--stop-speed", repr(scen.stop_speed),
                    "--delay-mean", repr(delay.mean), "--delay-amplitude", repr(delay.amplitude),
                    "--delay-frequency", repr(delay.frequency), "--sensors", scen.sensor_preset,
                    "--wheel-teeth", str(scen.plant.sensors.wheel_teeth), "--summary", str(work / "ecu.json"),
                    *ecu_extra]
        sensor_args = ["--sensors", sensors] if sensors is not None else []
        plant_args = [scenario_path, *transport.args, *profile_args, *sensor_args, "--clock", clock, "--dt", repr(dt),
                      "--trace", str(work / "trace.npz"), "--summary", str(work / "plant.json"),
                      "--peer-timeout", repr(peer_timeout), *plant_extra]
        counter = FrameCounter()
        listeners: list[can.Listener] = [counter]
        writer = can.Logger(str(log_path)) if log_path else None
        if writer is not None:
            listeners.append(writer)
        try:
            # Supervised: a dead transport is a bounded bus fault, not a spinning thread.
            log_bus = SupervisedBus(fd_bus_config(transport.config) if secure else transport.config,
                                    give_up_after=2.0)
        except BaseException:
            if writer is not None:
                writer.stop()
            raise
        notifier = can.Notifier(log_bus, listeners, timeout=0.05)
        started = time.monotonic()
        failure: RunFailed | None = None
        try:
            if transport.in_process:
                key_args = ["--key-file", str(keys.path)] if keys is not None else []   # threads: no command line
                _run_in_process([*ecu_args, *key_args], [*plant_args, *key_args], transport, timeout, stop)
            else:
                _run_processes(ecu_args, plant_args, transport, counter, timeout, stop,
                               env=keys.env if keys is not None else None)
        except RunFailed as exc:
            failure = exc
        finally:
            wall = time.monotonic() - started
            counter.wait_quiet(0.2, limit=15.0)   # the logger has taken every frame on the bus
            notifier.stop()             # also stops the listeners: the log is flushed and closed
            try:
                log_bus.shutdown()
            except Exception:           # a dead transport: nothing left to close cleanly
                log.debug("log bus shutdown failed", exc_info=True)
        import json

        ecu_summary = json.loads((work / "ecu.json").read_text()) if (work / "ecu.json").exists() else {}
        plant_summary = json.loads((work / "plant.json").read_text()) if (work / "plant.json").exists() else {}
        metrics: StopMetrics | None = None
        trace: dict[str, np.ndarray] = {}
        if (work / "trace.npz").exists():
            metrics, trace = _metrics_from_trace(work / "trace.npz", plant_summary.get("wall_time_s") or wall)
        elif failure is None:
            failure = RunFailed(f"the plant wrote no trace; plant summary: {plant_summary}")
    logged = None
    if log_path:
        try:
            logged = sum(1 for _ in can.LogReader(str(log_path)))
        except Exception as exc:   # a log cut short by a dead transport: say so, keep the rest
            log.warning("the log %s cannot be read back: %s", log_path, exc)
    lost, unlogged = frame_accounting(ecu_summary, plant_summary, logged)
    first, last = counter.first, counter.last
    span = (last - first) if first is not None and last is not None and last != first else 0.0
    # The run's simulated span: from its first step (−onset after a lead-in) to its end.
    sim_span = float(trace["final"][0]) - (float(trace["time"][0]) if trace.get("time") is not None and
                                            len(trace["time"]) else 0.0) if "final" in trace else 0.0
    # Bus load on the rig's own time base: bits / simulated time (real time in realtime runs).
    base = sim_span if clock == "lockstep" else span
    load = 100.0 * counter.bits / base / transport.bitrate if base > 0 else float("nan")
    extra: dict[str, Any] = {"profile": profile}
    if counter.data_bits and base > 0:
        data_bitrate = float(transport.config.get("data_bitrate") or fd_layout().data_bitrate)
        load += 100.0 * counter.data_bits / base / data_bitrate
        extra["data_bitrate"] = data_bitrate
    if keys is not None:
        extra["key_file"] = str(keys.kept) if keys.kept is not None else None
    result = RigResult(metrics, transport, clock, trace, ecu_summary, plant_summary,
                       _frames_by_name(counter.frames), load, Path(log_path) if log_path else None, wall,
                       completed=failure is None, reason=failure.reason if failure else None,
                       lost_frames=lost, unlogged_frames=unlogged, extra=extra)
    if failure is not None:
        failure.result = result
        raise failure
    return result


class ChildProcesses:
    """The rig's children in one process group of their own: started with the parent's
    PID in their environment (``abs_common.process.die_with_parent``), watched, and
    stopped — SIGTERM, then SIGKILL after a bounded wait — on every exit path."""

    def __init__(self, leader: subprocess.Popen[str] | None = None, *, env: dict[str, str] | None = None) -> None:
        self.env = env or {}                   # added to the children's environment (the key file's path)
        self.children: list[tuple[str, subprocess.Popen[Any]]] = []
        self.watched: list[tuple[str, subprocess.Popen[Any]]] = []
        self.group = leader.pid if leader is not None else 0

    def watch(self, name: str, proc: subprocess.Popen[Any]) -> None:
        """Watch a process another owner stops (the transport server: ``open_transport``)."""
        self.watched.append((name, proc))

    def start(self, name: str, args: Sequence[str]) -> subprocess.Popen[bytes]:
        proc = subprocess.Popen([sys.executable, *args], process_group=self.group,
                                env={**os.environ, **self.env, PARENT_ENV: str(os.getpid())})
        if not self.group:
            self.group = proc.pid
        self.children.append((name, proc))
        return proc

    def dead(self) -> tuple[str, subprocess.Popen[Any], int] | None:
        """The first child (or watched process) that has exited, with its code."""
        for name, proc in (*self.children, *self.watched):
            code = proc.poll()
            if code is not None:
                return name, proc, code
        return None

    def stop_all(self, timeout: float) -> None:
        """SIGTERM to every live child, a wait of up to ``timeout`` s for all, then SIGKILL."""
        for _, proc in self.children:
            if proc.poll() is None:
                proc.terminate()
        deadline = time.monotonic() + timeout
        for _, proc in self.children:
            try:
                proc.wait(max(deadline - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _run_processes(ecu_args: list[str], plant_args: list[str], transport: Transport, counter: FrameCounter,
                   timeout: float, stop: threading.Event, *, env: dict[str, str] | None = None) -> None:
    """The ECU and the plant as processes, watched until the plant ends the stop.

    Raises:
        RunFailed: a child or the transport died, the plant gave up (exit 3: no ECU
            answered), ``timeout`` passed or ``stop`` was set.
    """
    children = ChildProcesses(transport.server, env=env)
    if transport.server is not None:
        children.watch("transport (python-can-remote server)", transport.server)
    started = time.monotonic()
    failure: RunFailed | None = None
    try:
        children.start("ECU", ["-m", "ecu", *ecu_args])   # watched through children.dead()
        plant = children.start("plant", ["-m", "plant_sim", *plant_args])
        while failure is None:
            if stop.wait(0.05):
                failure = RunFailed("interrupted: the ECU and the plant were stopped", exit_code=130)
                break
            code = plant.poll()
            if code == 0:
                return
            elapsed = time.monotonic() - started
            if code is not None:
                exit_code = 3 if code == 3 else 4
                failure = RunFailed(f"the plant process (pid {plant.pid}) {_signal_text(code)} after {elapsed:.1f} s"
                                    + (": no ECU answered" if code == 3 else ""), exit_code=exit_code)
            elif (dead := children.dead()) is not None:
                name, proc, dead_code = dead
                failure = RunFailed(f"the {name} (pid {proc.pid}) {_signal_text(dead_code)} after {elapsed:.1f} s, "
                                    "before the stop ended")
            elif counter.error is not None:
                failure = RunFailed(f"the transport failed after {elapsed:.1f} s: {counter.error!r}")
            elif elapsed > timeout:
                failure = RunFailed(f"the run did not finish within {timeout:g} s")
    finally:
        # The plant first (it writes its trace), the ECU given time to wind down (an
        # emulated guest under a frame flood is slow), the server last.
        children.stop_all(30.0)
    raise failure


def _run_in_process(ecu_args: list[str], plant_args: list[str], transport: Transport, timeout: float,
                    stop: threading.Event) -> None:
    """Both nodes as threads on python-can's virtual bus (the last-resort transport),
    built from the same flags and through the same configuration path as the processes.

    Raises:
        BusFault: the run did not finish within ``timeout`` s.
    """
    import ecu.__main__ as ecu_main
    import plant_sim.__main__ as plant_main
    from abs_common.bus import bus_config_from_namespace
    from abs_common.process import write_json
    from ecu.config import build_core, ecu_config
    from ecu.node import EcuNode
    from plant_sim.node import PlantNode
    from plant_sim.scenario import load_scenario
    from plant_sim.settings import plant_node_config

    channel_args = ["-i", "virtual", "-c", transport.config["channel"]]
    ecu_ns = ecu_main.build_parser().parse_args([*channel_args, *ecu_args])
    plant_ns = plant_main.build_parser().parse_args([plant_args[0], *channel_args, *plant_args[1:]])
    # The process mains install signal handlers; threads must not, so build the nodes here.
    ecu_cfg = ecu_config(ecu_ns)
    ecu_node = EcuNode(open_bus(bus_config_from_namespace(ecu_ns)), ecu_cfg, core=build_core(ecu_cfg))
    plant_node = PlantNode(open_bus(bus_config_from_namespace(plant_ns)),
                           load_scenario(plant_ns.scenario).with_sensors(plant_ns.sensors), plant_node_config(plant_ns))
    ecu_stop, plant_stop = threading.Event(), threading.Event()
    failure: list[BaseException] = []

    def plant_run() -> None:
        try:
            with plant_node:
                plant_node.run(plant_stop)
        except BaseException as exc:     # re-raised in the caller's thread
            failure.append(exc)

    ecu_thread = threading.Thread(target=lambda: ecu_node.run(ecu_stop), name="ecu", daemon=True)
    plant_thread = threading.Thread(target=plant_run, name="plant", daemon=True)
    ecu_thread.start()
    plant_thread.start()
    try:
        deadline = time.monotonic() + timeout
        while plant_thread.is_alive() and time.monotonic() < deadline and not stop.is_set():
            plant_thread.join(0.05)
        if plant_thread.is_alive():
            plant_stop.set()
            plant_thread.join(5.0)
            if stop.is_set():
                raise RunFailed("interrupted: the ECU and the plant were stopped", exit_code=130)
            raise RunFailed(f"the run did not finish within {timeout:g} s")
        if failure:
            exc = failure[0]
            if isinstance(exc, PeerMissing):
                raise RunFailed(f"the plant gave up: {exc}", exit_code=3) from exc
            raise RunFailed(f"the plant thread failed: {exc!r}") from exc
    finally:
        ecu_stop.set()
        ecu_thread.join(5.0)
        ecu_node.close()
        plant_node.save_trace(plant_ns.trace)
        write_json(plant_ns.summary, plant_node.summary())
        write_json(ecu_ns.summary, ecu_node.summary())
