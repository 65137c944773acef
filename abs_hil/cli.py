"""``abs-hil``: the rig's command line.

    abs-hil sim SCENARIO      the closed loop offline (no bus), faster than real time
    abs-hil run SCENARIO      the ECU and the plant as two processes on a CAN bus
    abs-hil ecu / plant       one side only (also ``python -m ecu`` / ``python -m plant_sim``)
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from abs_common.errors import AbsHilError


def _add_sim(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run a scenario offline (no bus), faster than real time",
                       description="Run the closed loop of a scenario without a bus.")
    p.add_argument("scenario", help="a scenario TOML file, or the name of a shipped one (paper, …)")
    p.add_argument("--dt", type=float, default=1e-3, help="control step, s (default 0.001)")
    p.add_argument("--controller", default="ndo", help="controller (default ndo)")
    p.add_argument("--gains", default="tuned", help="NDO gain preset: tuned (default) or paper")
    p.add_argument("--quantise", action="store_true",
                   help="apply the DBC's resolution to sensors, slip target and commands, as the bus does")
    p.add_argument("--json", metavar="FILE", help="write the metrics as JSON")
    p.add_argument("--plot", metavar="FILE", help="write the Figures 4–8 panels as one PNG")
    p.add_argument("--csv", metavar="FILE", help="write the per-step trace as CSV")
    p.set_defaults(func=_cmd_sim)


def _cmd_sim(args: argparse.Namespace) -> int:
    from plant_sim.scenario import load_scenario

    from ecu.registry import make_controller
    from .report import METRIC_UNITS, print_table, write_json
    from .sim import run_offline

    scenario = load_scenario(args.scenario)
    if not 0.0 < args.dt <= 0.02:
        raise SystemExit(f"abs-hil sim: --dt: expected a step in (0, 0.02] s, but got {args.dt}")
    controller = make_controller(args.controller, gains=args.gains, delay=scenario.plant.delay)
    kwargs = {}
    if args.quantise:
        from abs_common.codec import default_codec

        from .sim import bus_quantisers

        kwargs = bus_quantisers(default_codec())
    result = run_offline(scenario, controller, args.dt, **kwargs)
    metrics = result.metrics.as_dict()
    print_table(f"abs-hil sim: {scenario.name}, controller {controller.name}, dt = {args.dt * 1e3:g} ms",
                metrics, units=METRIC_UNITS)
    if args.json:
        write_json(args.json, {"scenario": scenario.name, "controller": controller.name, "dt": args.dt,
                               "quantised": bool(args.quantise), **metrics})
    if args.csv:
        result.trace.write_csv(args.csv)
    if args.plot:
        from .plot import plot_run

        plot_run(result.trace.columns, args.plot, theta=result.trace.theta,
                 title=f"{scenario.name}: {controller.name}, slip MAE {result.metrics.slip_mae:.4f}",
                 surface_changes=scenario.surface_change_times)
    return 0


COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_sim]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="abs-hil", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except AbsHilError as exc:
        print(f"abs-hil {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
