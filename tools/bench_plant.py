"""Benchmark of plant_sim.model.Plant: µs per 1 ms step and μ(λ) evaluations per step.

    python tools/bench_plant.py [--repeat R]

Cases (valve commands are recorded first, then only ``Plant.step`` is timed, each
step on its own with ``time.perf_counter_ns``; best of R runs):

- paper stop: scenarios/paper.toml (snow → dry → wet from 40.26 m/s, the paper's
  d1, d2 and delay) with the commands of ecu.ndo.NdoController, until v < 1 m/s;
  falls back to the crude ABS below if the controller cannot be run;
- braking, dry, 30 m/s: a crude slip-threshold ABS (build / hold / dump decided
  every 6 ms, plus stretches where the duty changes at every step), 2 s;
- low speed, dry, 6 → 1 m/s: the same ABS where the slip dynamics are stiff.

A calibration loop (``sum(range(1000))``, timed the same way: median of single
runs) is printed alongside; on another machine, or a busy one, every number
scales with it (about 8 µs on an idle 2020s x86 core with CPython 3.11). Medians
are robust to preemption; means are not.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from abs_common.frames import ValveCommand  # noqa: E402
from abs_common.params import SURFACES  # noqa: E402
from plant_sim.config import PlantConfig, Sine, SurfaceChange  # noqa: E402
from plant_sim.model import Plant  # noqa: E402

D1 = (Sine(10.0, 3.0),)
D2 = (Sine(1.34045e7, 1.5), Sine(8.0427e6, 4.0, 1.0), Sine(5.3618e6, 9.0, 2.0))
DT = 1e-3
STOP_SPEED = 1.0


def crude_abs(config: PlantConfig, steps: int, block: int = 6) -> list[ValveCommand]:
    """Valve commands from a slip-threshold bang-bang ABS run on the plant itself."""
    plant = Plant(config)
    commands: list[ValveCommand] = []
    current = ValveCommand(1.0, 0.0)
    for k in range(steps):
        w, v, x2, *_ = plant.state
        if v < STOP_SPEED:
            break
        if k % block == 0:
            target = plant.surface.slip_target
            slip = (v - config.params.wheel_radius * w) / max(v, 0.1)
            if slip > 1.4 * target and x2 > 3e5:
                current = ValveCommand(0.0, 0.7)
            elif slip < 0.6 * target and x2 < 6e6:
                current = ValveCommand(0.6, 0.0)
            else:
                current = ValveCommand(0.0, 0.0)
        command = current
        if 200 <= k % 1000 < 260:
            s = math.sin(2.0 * math.pi * k / 13.0)
            command = ValveCommand(max(0.0, 0.3 * s), max(0.0, -0.3 * s))
        commands.append(command)
        plant.step(command, DT)
    return commands


def paper_commands() -> tuple[PlantConfig, list[ValveCommand], str]:
    """The paper scenario and the NDO controller's commands over one stop."""
    from plant_sim.scenario import load_scenario

    config = load_scenario("paper").plant
    try:
        from ecu.base import ControllerInput
        from ecu.ndo import NdoController

        controller = NdoController()
        controller.reset()
        plant = Plant(config)
        reading = plant.reading()
        commands: list[ValveCommand] = []
        while reading.vehicle_speed >= STOP_SPEED and len(commands) < 20000:
            command = controller.step(ControllerInput(reading.wheel_speed, reading.chamber_pressure,
                                                      reading.vehicle_speed, plant.surface.slip_target), DT)
            commands.append(command)
            reading = plant.step(command, DT)
        return config, commands, "NDO controller"
    except Exception as exc:  # the controller is someone else's moving target: fall back
        return config, crude_abs(config, 20000), f"crude ABS ({type(exc).__name__}: {exc})"


def time_run(config: PlantConfig, commands: list[ValveCommand], repeat: int) -> dict[str, float]:
    """Median and mean µs/step (best of ``repeat`` runs), μ evaluations and hydraulic sub-steps per step."""
    best: dict[str, float] | None = None
    n = len(commands)
    for _ in range(repeat):
        plant = Plant(config)
        clock = time.perf_counter_ns
        samples = []
        for command in commands:
            t0 = clock()
            plant.step(command, DT)
            samples.append(clock() - t0)
        samples.sort()
        result = {
            "median": statistics.median(samples) / 1e3,
            "p90": samples[int(0.9 * n)] / 1e3,
            "mean": sum(samples) / n / 1e3,
            "evals": plant.friction_evaluations / n,
            "hyd": plant.hydraulic_substeps / n,
        }
        if best is None or result["median"] < best["median"]:
            best = result
    assert best is not None
    return best


def calibration() -> float:
    """µs for sum(range(1000)): median of 3000 single timings (like the steps)."""
    clock = time.perf_counter_ns
    samples = []
    for _ in range(3000):
        t0 = clock()
        sum(range(1000))
        samples.append(clock() - t0)
    return statistics.median(samples) / 1e3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs per case; the best is reported (default 5)")
    args = parser.parse_args(argv)

    dry = (SurfaceChange(0.0, SURFACES["dry"]),)
    paper_config, paper, source = paper_commands()
    fast = PlantConfig(surfaces=dry, d1=D1, d2=D2, initial_vehicle_speed=30.0)
    slow = PlantConfig(surfaces=dry, d1=D1, d2=D2, initial_vehicle_speed=6.0)
    cases = [
        (f"paper stop, 40.26 m/s -> 1 m/s", paper_config, paper),
        ("braking, dry, 30 m/s, 2 s", fast, crude_abs(fast, 2000)),
        ("low speed, dry, 6 -> 1 m/s", slow, crude_abs(slow, 2000)),
    ]
    cal_before = calibration()
    print(f"Plant.step at dt = 1 ms, CPython {sys.version.split()[0]}; paper commands from: {source}")
    print(f"{'case':30s} {'steps':>6s} {'median':>7s} {'p90':>7s} {'mean':>7s} {'μ evals':>8s} {'hyd sub':>8s} {'total':>7s}")
    print(f"{'':30s} {'':>6s} {'µs':>7s} {'µs':>7s} {'µs':>7s} {'/step':>8s} {'/step':>8s} {'s':>7s}")
    for name, config, commands in cases:
        r = time_run(config, commands, args.repeat)
        print(f"{name:30s} {len(commands):6d} {r['median']:7.1f} {r['p90']:7.1f} {r['mean']:7.1f} "
              f"{r['evals']:8.1f} {r['hyd']:8.2f} {r['median'] * len(commands) / 1e6:7.3f}")
    cal = min(cal_before, calibration())
    print(f"calibration: sum(range(1000)) = {cal:.1f} µs, timed like the steps (≈ 8 µs on an idle core); "
          "'total' = median × steps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
