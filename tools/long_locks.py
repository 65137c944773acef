"""Diagnostic: why a sweep's long wheel locks happened. Every row of a sweep whose longest
lock exceeds ``--min-lock`` s is run again offline, exactly as its cell ran
(``abs_hil.sweep.cells.compute_cell``'s builder: the row's scenario file, controller,
preset, slip-target mode and sensor preset), and the ECU's plausibility monitor says
whether a check confirmed a fault, which one, and when (docs/plausibility.md).

    python tools/long_locks.py SWEEP_DIR [--min-lock 0.5] [--json FILE]

Prints one line per row (the lock again, to show it reproduces) and the counts by check
and by controller.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import tomllib
from pathlib import Path

from abs_hil.sim import offline_ecu, run_offline
from abs_hil.sweep import rows as rowfile
from plant_sim.family import with_family_sensors
from plant_sim.scenario import scenario_from_dict


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", help="a sweep's --out folder (rows.jsonl, scenarios/)")
    parser.add_argument("--min-lock", type=float, default=0.5, help="s of longest lock (default 0.5)")
    parser.add_argument("--json", help="write the rows found here")
    args = parser.parse_args()
    folder = Path(args.folder)
    rows = rowfile.latest(rowfile.read_journal(folder / rowfile.JOURNAL))
    found = []
    for row in rows:
        if row.get("status") != "ok" or not (row.get("longest_lock_s") or 0.0) > args.min_lock:
            continue
        text = (folder / rowfile.SCENARIO_FOLDER / row["scenario_file"]).read_text(encoding="utf-8")
        scenario = with_family_sensors(scenario_from_dict(tomllib.loads(text)), row["sensors"])
        core = offline_ecu(scenario, row["dt"], controller=row["controller"], gains=row["gains"],
                           slip_target=row["slip_target"], information=row["information"])
        result = run_offline(scenario, core, row["dt"], record="metrics")
        monitor = core.plausibility
        check, at = "", math.nan
        if monitor is not None and monitor.fault:
            check, at = monitor.check, monitor.confirmed_at
        found.append({"scenario_file": row["scenario_file"], "controller": f"{row['controller']}:{row['gains']}",
                      "slip_target": row["slip_target"], "sensors": row["sensors"],
                      "longest_lock_s": row["longest_lock_s"], "again_s": result.metrics.longest_lock_s,
                      "check": check, "confirmed_at_s": at, "delay_mean": row.get("delay_mean")})
        print(f"{row['scenario_file']} {row['controller']}:{row['gains']} {row['slip_target']}: lock "
              f"{row['longest_lock_s']:.3f} s (again {result.metrics.longest_lock_s:.3f}), "
              f"{check or 'no fault confirmed'}" + (f" at {at:.3f} s" if check else ""), flush=True)
    print(f"{len(found)} rows with a lock over {args.min_lock} s")
    print("by check:", dict(collections.Counter(f["check"] or "none" for f in found)))
    print("by controller and check:",
          dict(collections.Counter((f["controller"], f["check"] or "none") for f in found)))
    if args.json:
        Path(args.json).write_text(json.dumps(found, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
