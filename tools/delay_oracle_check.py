"""Diagnostic, not a verdict: how much of a controller's stop under the production sensors
the nominal delay costs, by running the same stops with the ECU told the exact delay law
(an oracle of the delay; docs/baselines.md, "The verdict under the production sensors").

    python tools/delay_oracle_check.py SCENARIO_DIR FIRST LAST [--controllers ndo,smc,lqr]

SCENARIO_DIR holds a sweep's drawn scenarios (``--out DIR`` gives DIR/scenarios); each of
evaluation-FIRST … LAST − 1 runs with the production preset (``with_family_sensors``, the
sweep's own seed), estimate mode, the ``family`` presets, delay model ``nominal`` and
``exact``. Only scenarios on which every run stopped count (the means are paired: the
same scenarios for every controller and model). Prints n, the mean stop distance /
friction-peak ideal per controller and model, and each controller's mean paired
difference to the first one's.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tomllib
from pathlib import Path

from abs_hil.acceptance import ideal_stop
from abs_hil.sim import offline_ecu, run_offline
from plant_sim.family import with_family_sensors
from plant_sim.scenario import scenario_from_dict


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", type=Path)
    p.add_argument("first", type=int)
    p.add_argument("last", type=int)
    p.add_argument("--controllers", default="ndo,smc,lqr")
    args = p.parse_args()
    controllers = args.controllers.split(",")
    models = ("nominal", "exact")
    ratios: dict[tuple[str, str], list[float]] = {(c, m): [] for c in controllers for m in models}
    for i in range(args.first, args.last):
        text = (args.folder / f"evaluation-{i:05d}.toml").read_text()
        scenario = with_family_sensors(scenario_from_dict(tomllib.loads(text)), "production")
        ideal = ideal_stop(scenario).stop_distance_m
        row = {}
        for controller in controllers:
            for model in models:
                ecu = offline_ecu(scenario, controller=controller, gains="family", slip_target="estimate",
                                  delay_model=model)
                row[(controller, model)] = run_offline(scenario, ecu, record="metrics").metrics.stop_distance_m
        if all(math.isfinite(d) for d in row.values()):          # every run stopped: a paired scenario
            for key, distance in row.items():
                ratios[key].append(distance / ideal)
    first = controllers[0]
    for (controller, model), values in ratios.items():
        paired = statistics.fmean(v - r for v, r in zip(values, ratios[(first, model)], strict=True))
        print(f"{controller:<6} {model:<8} n={len(values):<4} stop/ideal mean {statistics.fmean(values):.4f}"
              f"  minus {first} {paired:+.4f}")


if __name__ == "__main__":
    main()
