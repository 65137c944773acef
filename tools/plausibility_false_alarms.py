"""No-fault runs with the plausibility checks on: does any of them confirm a fault?

    PYTHONPATH=$PWD python tools/plausibility_false_alarms.py family evaluation --count 200 --mode hint
    PYTHONPATH=$PWD python tools/plausibility_false_alarms.py shipped

``family``: scenarios 0..count−1 of a scenario family (``plant_sim.family``), offline
(``abs_hil.sim.run_offline`` with ``offline_ecu``), bus quantisation on; ``shipped``: every
shipped scenario under both sensor presets, with and without quantisation. One line per
run that confirms a fault, then a summary line; exit status 1 if any did.
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv: list[str] | None = None) -> int:
    from abs_common.codec import default_codec
    from abs_hil.sim import bus_quantisers, offline_ecu, run_offline
    from plant_sim.family import draw_scenario, load_family
    from pathlib import Path

    import scenarios as shipped
    from plant_sim.scenario import load_scenario

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=("family", "shipped"))
    parser.add_argument("family", nargs="?", default="evaluation")
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--start", type=int, default=0)
    parser.add_argument("--mode", choices=("hint", "estimate"), default="hint", help="slip-target mode")
    parser.add_argument("--sensors", choices=("ideal", "production"), default=None,
                        help="family: run its scenarios with this sensor preset (default: the family's)")
    args = parser.parse_args(argv)
    quantise = bus_quantisers(default_codec())
    runs: list[tuple[str, object, bool]] = []
    if args.what == "family":
        spec = load_family(args.family)
        runs = [(f"{args.family}[{i}]", draw_scenario(spec, i).with_sensors(args.sensors), True)
                for i in range(args.start, args.start + args.count)]
    else:
        for name in sorted(p.stem for p in Path(shipped.__file__).parent.glob("*.toml")):
            for preset in ("ideal", "production"):
                scenario = load_scenario(name).with_sensors(preset)
                runs += [(f"{name}:{preset}:{'q' if q else 'exact'}", scenario, q) for q in (False, True)]
    alarms = 0
    started = time.perf_counter()
    for label, scenario, q in runs:
        core = offline_ecu(scenario, slip_target=args.mode)
        run_offline(scenario, core, **(quantise if q else {}), record="metrics")
        if core.fault:
            alarms += 1
            monitor = core.plausibility
            print(f"{label}: FAULT {core.fault} ({monitor.check if monitor else '?'}) at "
                  f"{monitor.confirmed_at if monitor else float('nan'):.4f} s", flush=True)
    print(f"{args.what} {args.family if args.what == 'family' else ''} mode {args.mode} "
          f"sensors {args.sensors or 'as given'}: {len(runs)} runs, "
          f"{alarms} with a confirmed plausibility fault ({time.perf_counter() - started:.0f} s)", flush=True)
    return 1 if alarms else 0


if __name__ == "__main__":
    sys.exit(main())
