"""``abs-hil``: the rig's command line.

    abs-hil sim SCENARIO      the closed loop offline (no bus), faster than real time
    abs-hil run SCENARIO      the ECU and the plant as two processes on a CAN bus
    abs-hil ecu / plant       one side only (also ``python -m ecu`` / ``python -m plant_sim``)
    abs-hil timing            control-loop jitter and latency against a peer on a bus
    abs-hil compare SCEN...   the NDO against the baselines, with the acceptance tests
    abs-hil faults SCENARIO   the fault campaign on the rig
    abs-hil keygen FILE       a fresh SecOC key set for --profile fd-secoc
    abs-hil verify-log LOG    verify the SecOC authenticators of a fd-secoc log
    abs-hil sweep FAMILY      Monte Carlo sweep of a scenario family on Dask distributed
    abs-hil tune CONTROLLERS  the tuning protocol on the tuning family (docs/tuning-protocol.md)
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from abs_common.errors import AbsHilError, RunFailed
from ecu.config import add_delay_model_arguments
from plant_sim.scenario import add_sensors_argument

from .sweep import add_parser as _add_sweep


def _add_sim(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run a scenario offline (no bus), faster than real time",
                       description="Run the closed loop of a scenario without a bus.")
    p.add_argument("scenario", help="a scenario TOML file, or the name of a shipped one (paper, …)")
    p.add_argument("--dt", type=float, default=1e-3, help="control step, s (default 0.001)")
    p.add_argument("--controller", default="ndo", help="controller (default ndo)")
    p.add_argument("--gains", default="tuned", help="NDO gain preset: tuned (default) or paper")
    p.add_argument("--slip-target", choices=("hint", "estimate"), default="hint",
                   help="hint (default): the surface's λ_opt from the bench (the paper's table); "
                        "estimate: the ECU's online estimate, no hint")
    p.add_argument("--information", choices=("ecu", "oracle"), default="ecu",
                   help="ecu (default): what the ECU process receives; oracle: smc, pi and lqr look the "
                        "true surface's friction curve up by the hint (offline only)")
    p.add_argument("--quantise", action="store_true",
                   help="apply the DBC's resolution to sensors, slip target and commands, as the bus does")
    p.add_argument("--json", metavar="FILE", help="write the metrics as JSON")
    p.add_argument("--plot", metavar="FILE", help="write the Figures 4–8 panels as one PNG")
    p.add_argument("--csv", metavar="FILE", help="write the per-step trace as CSV")
    add_sensors_argument(p)
    add_delay_model_arguments(p)
    p.set_defaults(func=_cmd_sim)


def _cmd_sim(args: argparse.Namespace) -> int:
    from abs_common.process import PLOT_SUFFIXES, check_output_path

    from plant_sim.scenario import load_scenario

    from .report import METRIC_UNITS, print_table, write_json
    from .sim import offline_ecu, run_offline

    scenario = load_scenario(args.scenario).with_sensors(args.sensors)
    check_output_path("--json", args.json)
    check_output_path("--csv", args.csv, (".csv",))
    check_output_path("--plot", args.plot, PLOT_SUFFIXES)
    core = offline_ecu(scenario, args.dt, controller=args.controller, gains=args.gains,
                       slip_target=args.slip_target, delay_model=args.delay_model, delay_nominal=args.delay_nominal,
                       information=args.information)
    controller = core
    kwargs = {}
    if args.quantise:
        from abs_common.codec import default_codec

        from .sim import bus_quantisers

        kwargs = bus_quantisers(default_codec())
    # Without a CSV or a plot only the metrics' columns are recorded (the same metrics, faster).
    record = "full" if args.csv or args.plot else "metrics"
    result = run_offline(scenario, core, args.dt, record=record, **kwargs)
    metrics = {**result.metrics.as_dict(), **result.extra}
    print_table(f"abs-hil sim: {scenario.name}, controller {controller.name}, dt = {args.dt * 1e3:g} ms"
                + (f", sensors {scenario.sensor_preset}" if scenario.sensor_preset != "ideal" else ""),
                metrics, units=METRIC_UNITS)
    if args.json:
        write_json(args.json, {"scenario": scenario.name, "controller": controller.name, "dt": args.dt,
                               "information": args.information, "quantised": bool(args.quantise),
                               "sensors": scenario.sensor_preset, **metrics})
    if args.csv:
        result.trace.write_csv(args.csv)
    if args.plot:
        from .plot import plot_run

        plot_run(result.trace.columns, args.plot, theta=result.trace.theta,
                 title=f"{scenario.name}: {controller.name}, slip MAE {result.metrics.slip_mae:.4f}",
                 surface_changes=scenario.surface_change_times)
    return 0


def _add_run(sub: argparse._SubParsersAction) -> None:
    from abs_common.bus import add_bus_arguments
    from abs_common.profile import add_profile_arguments

    p = sub.add_parser("run", help="run a scenario with the ECU and the plant as processes on a CAN bus",
                       description="Run a scenario on the rig: the ECU and the plant as two processes on one "
                                   "CAN bus (vcan0 if up, else a loopback python-can-remote bus, else "
                                   "python-can's in-process virtual bus), every frame logged.")
    p.add_argument("scenario", help="a scenario TOML file, or the name of a shipped one (paper, …)")
    add_bus_arguments(p)
    p.add_argument("--transport", choices=("socketcan", "remote", "virtual"),
                   help="force the embedded transport (default: the first that works)")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep (default): deterministic, equals abs-hil sim --quantise; realtime: "
                        "both sides on their own clocks")
    p.add_argument("--trigger", choices=("frame", "timer"), default="frame", help="ECU trigger in realtime")
    p.add_argument("--dt", type=float, default=1e-3, help="control step, s (default 0.001)")
    p.add_argument("--controller", default="ndo", help="controller (default ndo)")
    p.add_argument("--gains", default="tuned", help="NDO gain preset: tuned (default) or paper")
    p.add_argument("--slip-target", choices=("hint", "estimate"), default="hint",
                   help="hint (default): the bench's SlipTarget frames; estimate: the ECU's own")
    p.add_argument("--json", metavar="FILE", help="write metrics and bus statistics as JSON")
    p.add_argument("--log", metavar="FILE", help="log every frame (.blf, .asc, .log by extension; default "
                                                 "abs-hil-run.blf in a temporary folder)")
    p.add_argument("--plot", metavar="FILE", help="plot the run from the log, decoded with the DBC")
    add_profile_arguments(p)
    add_sensors_argument(p)
    add_delay_model_arguments(p)
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    import tempfile
    from pathlib import Path

    from abs_common.bus import bus_config_from_namespace
    from abs_common.busload import check_bus_carries
    from abs_common.errors import RunFailed
    from abs_common.params import require_range
    from abs_common.process import PLOT_SUFFIXES, check_output_path, log_suffixes, stop_on_signals
    from plant_sim.scenario import load_scenario

    from .report import METRIC_UNITS, print_table, write_json
    from .rig import open_transport, run_on_bus

    # Every input before any work: the scenario, the step, every output path.
    scenario = load_scenario(args.scenario).with_sensors(args.sensors)
    require_range("--dt", args.dt, 1e-4, 0.02)
    require_range("--delay-nominal", args.delay_nominal, 0.0, 0.5)
    delay_args = ([] if args.delay_model is None else ["--delay-model", args.delay_model]) + \
        ["--delay-nominal", repr(args.delay_nominal)]
    check_output_path("--json", args.json)
    check_output_path("--log", args.log, log_suffixes())
    check_output_path("--plot", args.plot, PLOT_SUFFIXES)
    if args.key_file is not None:                    # fd-secoc without it: a fresh key set per run
        from abs_common.profile import profile_settings

        profile_settings({"name": args.profile, "key_file": args.key_file})
    explicit = bus_config_from_namespace(args)
    stop = stop_on_signals()
    with tempfile.TemporaryDirectory(prefix="abs-hil-log-") as tmp:
        log_path = Path(args.log) if args.log else Path(tmp) / "abs-hil-run.blf"
        failure: RunFailed | None = None
        with open_transport(explicit, prefer=args.transport) as transport:
            check_bus_carries(transport.config, args.dt, preset=scenario.sensor_preset)
            print(f"abs-hil run: transport {transport.kind}: {transport.description}; clock {args.clock}",
                  flush=True)
            try:
                result = run_on_bus(args.scenario, transport=transport, clock=args.clock, dt=args.dt,
                                    controller=args.controller, gains=args.gains, trigger=args.trigger,
                                    slip_target=args.slip_target, log_path=log_path, stop=stop,
                                    profile=args.profile, key_file=args.key_file, sensors=args.sensors,
                                    ecu_extra=delay_args)
            except RunFailed as exc:
                failure = exc
                result = exc.result         # type: ignore[assignment]
                if stop.is_set() and getattr(stop, "signal", None) == "SIGTERM":
                    failure.exit_code = 143
        summary = result.as_dict() if result is not None else {"completed": False}
        if failure is not None:
            summary.update(completed=False, reason=failure.reason)
        if not args.log and summary.get("key_file"):
            summary["key_file"] = None          # kept beside the default log, whose folder goes now
        if args.json:
            write_json(args.json, {"scenario": args.scenario, "controller": args.controller, "dt": args.dt,
                                   "sensors": scenario.sensor_preset, **summary})
        if failure is not None:
            print(f"abs-hil run: {failure.reason}", file=sys.stderr)
            return failure.exit_code
        metrics = result.metrics
        assert metrics is not None              # a run that did not fail has its trace's metrics
        rows = {k: summary[k] for k in ("slip_mae", "slip_mae_settled", "max_slip", "stop_time_s",
                                         "stop_distance_m", "wheel_lock_s", "vehicle_stopped", "steps",
                                         "wall_time_s", "realtime_factor", "e2e_errors", "secoc_failures",
                                         "deadline_misses",
                                         "lost_frames", "unlogged_frames", "bus_load_percent")}
        rate = f"% of {transport.bitrate / 1e3:g} kbit/s" + (
            f" / {summary['data_bitrate'] / 1e6:g} Mbit/s" if "data_bitrate" in summary else "")
        print_table(f"abs-hil run: {metrics.steps} steps, profile {args.profile}, sensors "
                    f"{scenario.sensor_preset}", rows,
                    units={**METRIC_UNITS, "bus_load_percent": rate})
        print("  frames            " + ", ".join(f"{k} {v}" for k, v in summary["frames"].items()))
        if args.log:
            print(f"  log               {log_path}")
        if summary.get("key_file"):
            print(f"  keys              {summary['key_file']} (mode 0600: abs-hil verify-log {log_path})")
        if args.plot:
            from .logplot import plot_log

            plot_log(log_path, args.plot, title=f"{args.scenario} on {transport.kind} ({args.clock}), "
                                                f"slip MAE {metrics.slip_mae:.4f}",
                     dt=args.dt if args.clock == "lockstep" else None,
                     surface_changes=scenario.surface_change_times,
                     wheel_teeth=scenario.plant.sensors.wheel_teeth, start=scenario.plant.start_time)
    return 0


def _add_nodes(sub: argparse._SubParsersAction) -> None:
    import ecu.__main__ as ecu_main
    import plant_sim.__main__ as plant_main

    p = sub.add_parser("ecu", help="the ECU process alone (python -m ecu)", description=ecu_main.__doc__)
    ecu_main.build_parser(p)
    p.set_defaults(func=lambda args: ecu_main.main(args=args))
    p = sub.add_parser("plant", help="the plant process alone (python -m plant_sim)", description=plant_main.__doc__)
    plant_main.build_parser(p)
    p.set_defaults(func=lambda args: plant_main.main(args=args))


def _add_timing(sub: argparse._SubParsersAction) -> None:
    from . import timing

    timing.add_parser(sub)


def _add_faults(sub: argparse._SubParsersAction) -> None:
    from . import faults

    faults.add_parser(sub)


def _add_keys(sub: argparse._SubParsersAction) -> None:
    from . import keys

    keys.add_parsers(sub)


def _add_tune(sub: argparse._SubParsersAction) -> None:
    from . import tuning

    tuning.add_parser(sub)


def _add_compare(sub: argparse._SubParsersAction) -> None:
    from . import compare

    compare.add_parser(sub)


COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_sim, _add_run, _add_nodes, _add_timing,
                                                                _add_faults, _add_compare, _add_sweep, _add_tune,
                                                                _add_keys]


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
    except RunFailed as exc:
        print(f"abs-hil {args.command}: {exc.reason}", file=sys.stderr)
        return exc.exit_code
    except AbsHilError as exc:
        print(f"abs-hil {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"abs-hil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
