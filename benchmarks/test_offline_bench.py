"""One offline stop of the paper scenario, part by part (docs/speed.md): the plant step,
the controller step (the ECU's core, with its background slip-target estimator), and the
bookkeeping (``Plant.truth``, the trace recorder, the trace and the metrics), then the
whole ``run_offline`` and a sweep of stops on 1 and 2 worker processes.

    pytest benchmarks/test_offline_bench.py --benchmark-enable             # as installed
    ABS_HIL_PURE_PYTHON=1 pytest benchmarks/test_offline_bench.py --benchmark-enable

The first line runs the compiled modules where they are built (abs_common.compiled);
the second the pure-Python source. The terminal summary lists µs per control step for
each part (``Plant.truth`` alone: the truth part minus the plant part) and the sweep's
stops per second with its efficiency (rate / (workers × the one-worker rate)). No timed
asserts.

Instruction counts (deterministic, also under load), by difference from a run that
only records the stop (PART = none):

    valgrind --tool=callgrind --callgrind-out-file=/dev/null \\
        python benchmarks/test_offline_bench.py PART

PART: none, plant, truth, controller, recorder or loop (minus none: per stop), or
finish (minus recorded: the trace and the metrics once).

Each part replays what the whole stop handed it (commands, sensor readings, hints,
truths), recorded once by a proxy around the plant: the replay runs the real objects,
fresh, on the same inputs, so the parts add up to the loop minus its own glue.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

if __name__ == "__main__":   # run as a script (callgrind): the repository's packages
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from abs_common.compiled import native_state
from abs_common.frames import PlantTruth, SensorReading, SlipTargetHint, ValveCommand
from abs_hil.metrics import stop_metrics
from abs_hil.sim import TraceRecorder, offline_ecu, run_offline
from plant_sim.scenario import Scenario, load_scenario
from plant_sim.settings import build_plant

DT = 1e-3
_RESULTS: dict[str, tuple[int, float]] = {}
"""part → (steps, median s of a whole stop)."""
_SWEEP: dict[int, float] = {}
"""workers → stops per second."""


@dataclass
class Recorded:
    """What each part of the loop was handed over one stop, step by step."""

    scenario: Scenario
    commands: list[ValveCommand]
    readings: list[SensorReading]            # what the core saw at each step
    hints: list[SlipTargetHint]              # the hint handed to the core at each step
    truths: list[PlantTruth]
    slip_targets: list[float]


class _RecordingPlant:
    """Delegates to a real plant and keeps what crosses its boundary (run_offline takes
    any object with reading, truth, surface and step)."""

    def __init__(self, plant: Any, out: Recorded) -> None:
        self._plant = plant
        self._out = out
        self._reading = plant.reading()

    def reading(self) -> SensorReading:
        return self._plant.reading()

    def truth(self) -> PlantTruth:
        truth = self._plant.truth()
        self._out.truths.append(truth)
        return truth

    @property
    def surface(self) -> Any:
        return self._plant.surface

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)           # vehicle_speed, metrics_row, … as the plant has them

    def step(self, command: ValveCommand, dt: float) -> SensorReading:
        out = self._out
        surface = self._plant.surface
        out.readings.append(self._reading)
        out.hints.append(SlipTargetHint(surface.slip_target, surface.code))
        out.slip_targets.append(surface.slip_target)
        out.commands.append(command)
        self._reading = self._plant.step(command, dt)
        return self._reading


def record(name: str = "paper") -> Recorded:
    """Run the stop once through the recording proxy."""
    scenario = load_scenario(name)
    out = Recorded(scenario, [], [], [], [], [])
    run_offline(scenario, offline_ecu(scenario, DT), DT, plant=_RecordingPlant(build_plant(scenario), out))
    del out.truths[len(out.commands):]       # the loop's last truth() ends the run, without a step
    return out


# --------------------------------------------------------------------------- the parts

def part_plant(rec: Recorded, steps: int) -> None:
    """Plant.step on the recorded commands."""
    plant = build_plant(rec.scenario)
    step = plant.step
    for command in rec.commands[:steps]:
        step(command, DT)


def part_plant_truth(rec: Recorded, steps: int) -> None:
    """Plant.truth() then Plant.step, as the loop calls them (minus part_plant: the truth)."""
    plant = build_plant(rec.scenario)
    step = plant.step
    truth = plant.truth
    for command in rec.commands[:steps]:
        truth()
        step(command, DT)


def part_controller(rec: Recorded, steps: int) -> None:
    """EcuCore.hint and EcuCore.step (the NDO controller and the slip-target estimator)."""
    core = offline_ecu(rec.scenario, DT)
    core.reset()
    hint = core.hint
    step = core.step
    for k in range(min(steps, len(rec.commands))):
        hint(rec.hints[k])
        step(rec.readings[k], DT)


def part_recorder(rec: Recorded, steps: int) -> None:
    """TraceRecorder.record (one row and the core's diagnostics a step)."""
    core = offline_ecu(rec.scenario, DT)
    recorder = TraceRecorder()
    record_row = recorder.record
    truths, readings, targets, commands = rec.truths, rec.readings, rec.slip_targets, rec.commands
    for k in range(min(steps, len(commands))):
        truth = truths[k]
        r = readings[k]
        record_row(truth.time, (r.wheel_speed, r.vehicle_speed, r.chamber_pressure), truth, targets[k], commands[k],
                   core, r)


def _filled_recorder(rec: Recorded) -> TraceRecorder:
    core = offline_ecu(rec.scenario, DT)
    recorder = TraceRecorder()
    for k, truth in enumerate(rec.truths):
        r = rec.readings[k]
        recorder.record(truth.time, (r.wheel_speed, r.vehicle_speed, r.chamber_pressure), truth, rec.slip_targets[k],
                        rec.commands[k], core, r)
    return recorder


def part_finish(rec: Recorded, recorder: TraceRecorder) -> None:
    """Once a stop: the recorder's rows to numpy columns, then the metrics."""
    trace = recorder.trace()
    final = rec.truths[-1]
    scenario = rec.scenario
    stop_metrics(trace["time"], trace["slip"], trace["slip_target"], trace["vehicle_speed"], trace["distance"],
                 dt=DT, stop_speed=scenario.stop_speed, surface_changes=scenario.surface_change_times,
                 final_time=final.time, final_distance=final.distance, final_speed=final.vehicle_speed)


def part_loop(rec: Recorded, steps: int) -> None:
    """The whole run_offline (``abs-hil sim paper`` minus start-up and printing)."""
    run_offline(rec.scenario, offline_ecu(rec.scenario, DT), DT)


PARTS: dict[str, Callable[[Recorded, int], None]] = {
    "plant": part_plant, "truth": part_plant_truth, "controller": part_controller, "recorder": part_recorder,
    "loop": part_loop,
}


# --------------------------------------------------------------------------- pytest-benchmark

@pytest.fixture(scope="module")
def recorded() -> Recorded:
    return record()


class _Table:
    def pytest_terminal_summary(self, terminalreporter) -> None:
        tr = terminalreporter
        if _RESULTS:
            per_step = {name: median / steps * 1e6 for name, (steps, median) in _RESULTS.items()}
            if "truth" in per_step and "plant" in per_step:
                per_step["truth"] -= per_step["plant"]          # the truth part also steps the plant
            parts = ("plant", "controller", "truth", "recorder", "finish")
            if "loop" in per_step and all(p in per_step for p in parts):
                per_step["glue (loop − the parts)"] = per_step["loop"] - sum(per_step[p] for p in parts)
            tr.section(f"one offline stop of the paper scenario, µs per step ({native_state()})")
            labels = {"truth": "Plant.truth", "finish": "trace + metrics (once a stop)", "loop": "whole run_offline"}
            for name, value in per_step.items():
                tr.write_line(f"  {labels.get(name, name):32s} {value:9.2f}")
        if _SWEEP:
            tr.section("sweep of paper stops (process pool)")
            for workers, rate in sorted(_SWEEP.items()):
                efficiency = rate / (workers * _SWEEP[1]) if 1 in _SWEEP else float("nan")
                tr.write_line(f"  {workers} worker(s): {rate:6.2f} stops/s, efficiency {efficiency:.2f}")


@pytest.fixture(scope="module", autouse=True)
def _table(request):
    if not request.config.pluginmanager.has_plugin("offline-bench-table"):
        request.config.pluginmanager.register(_Table(), "offline-bench-table")
    yield


def _keep(name: str, bench, steps: int) -> None:
    stats = getattr(bench, "stats", None)
    if stats is not None and getattr(stats, "stats", None) is not None:
        _RESULTS[name] = (steps, stats.stats.median)


@pytest.mark.parametrize("part", list(PARTS))
def test_part(bench, recorded, part):
    """One round = the part over the whole stop (the truth part includes the plant's step)."""
    steps = len(recorded.commands)
    bench.pedantic(PARTS[part], args=(recorded, steps), rounds=5, iterations=1, warmup_rounds=1)
    _keep(part, bench, steps)


def test_finish(bench, recorded):
    """recorder.trace() and stop_metrics, once a stop (spread over its steps in the table)."""
    recorder = _filled_recorder(recorded)
    bench.pedantic(part_finish, args=(recorded, recorder), rounds=5, iterations=1, warmup_rounds=1)
    _keep("finish", bench, len(recorded.commands))


def _one_stop(_: int) -> float:
    scenario = load_scenario("paper")
    return run_offline(scenario, offline_ecu(scenario, DT), DT).metrics.slip_mae


@pytest.mark.parametrize("workers", [1, 2])
def test_sweep(workers):
    """Stops per second of ``4 × workers`` paper stops on a pool of ``workers`` processes
    (each process's first stop is its start-up, left out by a warm-up map)."""
    stops = 4 * workers
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(_one_stop, range(workers)))
        started = time.perf_counter()
        maes = list(pool.map(_one_stop, range(stops)))
        wall = time.perf_counter() - started
    assert len(set(maes)) == 1                        # the same stop every time
    _SWEEP[workers] = stops / wall


# --------------------------------------------------------------------------- callgrind driver

def main(argv: list[str]) -> int:
    """``python benchmarks/test_offline_bench.py PART``: record the stop, then run PART over it
    (``none``: nothing more; ``finish``: the trace and the metrics once)."""
    part = argv[0] if argv else "none"
    rec = record()
    if part == "finish":
        part_finish(rec, _filled_recorder(rec))
    elif part == "recorded":
        _filled_recorder(rec)
    elif part != "none":
        PARTS[part](rec, len(rec.commands))
    print(f"{part}: {len(rec.commands)} steps, {native_state()}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
