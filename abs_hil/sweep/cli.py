"""``abs-hil sweep``: the command line (see the package docstring for what it does)."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from abs_common.errors import ConfigError
from ecu.registry import INFORMATION

from .cells import Cell

DEFAULT_GAINS = "tuned"
"""The preset of a controller named without one (``family`` once the protocol has run)."""

DEFAULT_COUNT = 100
DEFAULT_TIME_LIMIT = 300.0
"""s: a cell's time limit (a stop of the shipped families takes about a second)."""
DEFAULT_MODES = ("hint", "estimate")


def add_parser(sub: argparse._SubParsersAction) -> None:
    from . import __doc__ as doc

    p = sub.add_parser("sweep", help="Monte Carlo sweep of a scenario family on Dask distributed",
                       description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("family", help="evaluation, tuning (the shipped families) or a family spec TOML file")
    p.add_argument("--count", type=int, default=DEFAULT_COUNT,
                   help=f"draw this many scenarios of the family (default {DEFAULT_COUNT})")
    p.add_argument("--controllers", help="comma-separated controllers, each NAME or NAME:PRESET (ndo:paper, "
                   "ndo:family-no-rbf; default all: ndo,rule,smc,pi,lqr)")
    p.add_argument("--gains", default=DEFAULT_GAINS,
                   help=f"the gain preset of a controller given without :PRESET (default {DEFAULT_GAINS}; "
                        "family: the tuning protocol's, docs/tuning-protocol.md)")
    p.add_argument("--slip-target", help="comma-separated slip-target modes (default hint,estimate)")
    p.add_argument("--sensors", help="comma-separated sensor presets (default the family's one)")
    p.add_argument("--oracle", action="store_true",
                   help="also the oracle rows: smc, pi and lqr with the true surface's friction curve by the "
                        "hint (information = oracle; hint mode only: in estimate mode they equal the ecu rows); "
                        "every row says its information")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on this Dask scheduler (tcp://HOST:8786) instead of an embedded LocalCluster")
    p.add_argument("--workers", type=int, metavar="N",
                   help="LocalCluster: this many worker processes, one thread each (default: one per core); "
                        "--scheduler: wait for at least N workers (default 1)")
    p.add_argument("--out", metavar="DIR", help="rows, scenario files and summary (default out/sweep-FAMILY)")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in --out: keep its ok rows, run the other cells")
    p.add_argument("--json", metavar="FILE", help="also write the summary JSON here (always in --out)")
    p.add_argument("--plot", metavar="FILE", help="stop distance / ideal per cell and the worst cases (PNG)")
    p.add_argument("--time-limit", type=float, default=DEFAULT_TIME_LIMIT, metavar="S",
                   help=f"a cell's time limit, s (default {DEFAULT_TIME_LIMIT:g}); past it the cell is an error row")
    p.set_defaults(func=run_command)


def _specs(text: str | None, default_gains: str) -> list[tuple[str, str]]:
    """``--controllers`` as (name, preset) pairs, each once (``ecu.registry.split_spec``)."""
    from ecu.registry import FACTORIES, split_spec

    if text is None:
        text = ",".join(FACTORIES)
    expected = (f"comma-separated controllers from {', '.join(FACTORIES)}, each NAME or NAME:PRESET "
                "(ecu.registry.presets), each once")
    if default_gains not in _all_presets():
        raise ConfigError("--gains", f"a preset name ({', '.join(sorted(_all_presets()))})", default_gains)
    specs = []
    for item in (n.strip() for n in text.split(",")):
        name = item.partition(":")[0]
        if name not in FACTORIES:
            raise ConfigError("--controllers", expected, text)
        try:
            specs.append(split_spec(item, default_gains))
        except ConfigError as exc:
            raise ConfigError("--controllers", f"{expected}; {item}: {exc.expected}", text) from exc
    if not specs or len(set(specs)) != len(specs):
        raise ConfigError("--controllers", expected, text)
    return specs


def _all_presets() -> set[str]:
    from ecu.registry import FACTORIES, presets

    return {g for name in FACTORIES for g in presets(name)}


def _unique(items: Sequence[str]) -> list[str]:
    return list(dict.fromkeys(items))


def cell_label(cell: Mapping[str, Any]) -> str:
    """A summary cell's name as the tables print it: ``smc:family/estimate/ideal`` and
    `` (oracle)`` for an oracle cell."""
    from ecu.registry import information_label

    name = "/".join(str(cell[k]) for k in ("slip_target", "sensors"))
    label = f"{cell['controller']}:{cell['gains']}/{name}"
    return label + information_label(str(cell.get("information")))


def _names(option: str, text: str | None, known: Sequence[str], default: Sequence[str]) -> list[str]:
    if text is None:
        return list(default)
    names = [n.strip() for n in text.split(",")]
    expected = f"comma-separated names from {', '.join(known)}, each once"
    if not names or any(n not in known for n in names) or len(set(names)) != len(names):
        raise ConfigError(option, expected, text)
    return names


def _count(option: str, value: int | None, low: int, high: int) -> int | None:
    if value is not None and not low <= value <= high:
        raise ConfigError(option, f"an integer in [{low}, {high}]", value)
    return value


@contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM ends the sweep as Ctrl-C does: its rows kept, the table and summary written."""
    def _raise(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_command(args: argparse.Namespace) -> int:
    from abs_common.frames import SENSOR_PRESETS
    from abs_common.process import PLOT_SUFFIXES, check_output_path
    from ecu.registry import oracle_runs, preset_digest
    from ecu.slip_estimator import SLIP_TARGET_MODES
    from plant_sim.family import draw_scenarios, load_family, scenario_file_name
    from plant_sim.scenario import write_scenario

    from . import rows as rowfile
    from .provenance import project_identity
    from .runner import Progress, open_client, run_cells, warm_up

    # Every input before any work.
    spec = load_family(args.family)
    count = _count("--count", args.count, 1, 100_000)
    assert count is not None
    specs = _specs(args.controllers, args.gains)
    modes = _names("--slip-target", args.slip_target, SLIP_TARGET_MODES, DEFAULT_MODES)
    sensors = _names("--sensors", args.sensors, SENSOR_PRESETS, (spec.sensors,))
    workers = _count("--workers", args.workers, 1, 1024)
    if not (math.isfinite(args.time_limit) and 0.0 < args.time_limit <= 86_400.0):
        raise ConfigError("--time-limit", "a number of seconds in (0, 86400]", args.time_limit)
    check_output_path("--json", args.json, (".json",))
    check_output_path("--plot", args.plot, PLOT_SUFFIXES)
    out = Path(args.out) if args.out else Path("out") / f"sweep-{spec.name}"
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", "a folder (or a path to make one at)", str(out))
    journal_path = out / rowfile.JOURNAL
    earlier: list[dict[str, Any]] = []
    if journal_path.exists() and journal_path.stat().st_size > 0:
        if not args.resume:
            raise ConfigError("--out", f"a folder without an earlier sweep's rows ({journal_path} exists): give "
                              "--resume to continue that sweep, or another --out", str(out))
        earlier = rowfile.resume_rows(journal_path, spec.digest, spec.name,
                                       {(c, g): preset_digest(c, g) for c, g in specs})

    # The scenario files: drawn, written by the scenario writer, sent as the files' text.
    scenario_folder = out / rowfile.SCENARIO_FOLDER
    scenario_folder.mkdir(parents=True, exist_ok=True)
    texts: dict[str, str] = {}
    indices: dict[str, int] = {}
    for index, scenario in enumerate(draw_scenarios(spec, count)):
        path = write_scenario(scenario, scenario_folder / scenario_file_name(scenario))
        texts[path.name] = path.read_text(encoding="utf-8")
        indices[path.name] = index
    infos = [info for info in INFORMATION if info == "ecu" or args.oracle]
    wanted = [Cell(name, c, m, s, info, gains=g) for name in texts for c, g in specs for m in modes for s in sensors
              for info in infos if info == "ecu" or oracle_runs(c, m)]
    done = {rowfile.row_key(r) for r in earlier if r.get("status") == "ok"}
    todo = [cell for cell in wanted if cell.key not in done]
    identity = project_identity()
    context = {"dt": spec.dt, "time_limit_s": args.time_limit, "family": spec.name, "spec_hash": spec.digest,
               "seed": spec.seed, **identity}
    where = f"scheduler {args.scheduler}" if args.scheduler else "a LocalCluster"
    oracle_text = f" + {sum(c.information == 'oracle' for c in wanted)} oracle cells" if args.oracle else ""
    print(f"abs-hil sweep: {spec.name} (spec {spec.digest}), {count} scenarios × {len(specs)} controllers × "
          f"{len(modes)} slip-target modes × {len(sensors)} sensor presets{oracle_text} = {len(wanted)} cells, "
          f"{len(wanted) - len(todo)} done before; on {where}; out {out}", flush=True)

    started = time.perf_counter()
    computed: list[dict[str, Any]] = []
    workers_seen = 0
    wall = 0.0
    startup = math.nan
    completed = False
    connected = False
    try:
        with _sigterm_interrupts():
            progress = None
            if todo:
                with open_client(args.scheduler, workers) as client:
                    identities = warm_up(client)
                    connected = True
                    workers_seen = len(identities)
                    commits = {str(i.get("project_commit")) for i in identities.values()}
                    if commits - {identity["project_commit"]}:
                        print(f"abs-hil sweep: warning: workers run commit {', '.join(sorted(commits))}, "
                              f"this process {identity['project_commit']}", file=sys.stderr)
                    startup = time.perf_counter() - started
                    progress = Progress(len(todo), label="abs-hil sweep")
                    with rowfile.Journal(journal_path) as journal:
                        def on_row(row: dict[str, Any]) -> None:
                            journal.write(row)
                            computed.append(row)
                            progress.update(row)

                        result = run_cells(client, todo, texts, context, dt=spec.dt, time_limit=args.time_limit,
                                           on_row=on_row, indices=indices)
                    wall = result.wall_time_s
                    workers_seen = max(workers_seen, result.workers)
            if progress is not None:
                progress.close()
        completed = True
    finally:
        if completed or connected or earlier:
            summary = _finish(spec, out, count, specs, modes, sensors, infos, wanted, earlier, computed,
                              completed=completed, workers=workers_seen, wall=wall, startup=startup,
                              time_limit=args.time_limit, scheduler=args.scheduler, identity=identity,
                              json_path=args.json)
        if not completed and connected:
            print(f"abs-hil sweep: {len(computed)} new rows kept in {journal_path}; --resume runs the rest",
                  file=sys.stderr)
    _print_summary(summary)
    if args.plot:
        from .plot import plot_sweep

        plot_sweep(summary["runs"], summary["summary"], args.plot,
                   title=f"{spec.name}: {count} scenarios, stop distance / friction-peak ideal")
    return 0


def _finish(spec: Any, out: Path, count: int, specs: list[tuple[str, str]], modes: list[str], sensors: list[str],
            infos: list[str], wanted: list[Cell], earlier: list[dict[str, Any]], computed: list[dict[str, Any]], *,
            completed: bool, workers: int, wall: float, startup: float, time_limit: float, scheduler: str | None,
            identity: dict[str, str], json_path: str | None) -> dict[str, Any]:
    """Write the rows table (every row in the journal) and the summary JSON (the cells asked for)."""
    from abs_common.process import write_json

    from . import rows as rowfile
    from .summary import summarise

    wanted_keys = {cell.key for cell in wanted}
    all_rows = rowfile.latest([*earlier, *computed])
    rowfile.write_table(all_rows, out / rowfile.TABLE)
    runs = [r for r in all_rows if rowfile.row_key(r) in wanted_keys]
    computed_now = sum(1 for r in computed if rowfile.row_key(r) in wanted_keys)
    ok_now = sum(1 for r in computed if r.get("status") == "ok")
    summary = {
        "family": spec.name, "spec_hash": spec.digest, "spec_file": spec.source, "count": count,
        "controllers": [f"{c}:{g}" for c, g in specs], "slip_targets": modes, "sensors": sensors,
        "information": infos,
        "completed": completed and len(runs) == len(wanted),
        "runs": runs, "failed": sum(1 for r in runs if r.get("status") != "ok"),
        "workers": workers, "wall_time_s": wall, "startup_s": startup,
        "stops_per_second": ok_now / wall if wall > 0 else None,
        "cpu_time_s": sum(r.get("cell_cpu_time_s") or 0.0 for r in computed),
        "rows_computed": computed_now, "rows_resumed": len(runs) - computed_now,
        "time_limit_s": time_limit, "scheduler": scheduler, "provenance": identity,
        "rows_file": str(out / rowfile.TABLE), "journal": str(out / rowfile.JOURNAL),
        "scenario_folder": str(out / rowfile.SCENARIO_FOLDER),
        "summary": summarise(runs, _unique([c for c, _ in specs]),
                             {"gains": _unique([g for _, g in specs]), "slip_target": modes, "sensors": sensors,
                              "information": infos},
                             reference_gains=next((g for c, g in specs if c == "ndo"), None)),
    }
    write_json(out / rowfile.SUMMARY, summary)
    if json_path:
        write_json(json_path, summary)
    return summary


def _print_summary(summary: dict[str, Any]) -> None:
    from ..report import format_value

    rate = summary["stops_per_second"]
    print(f"  {len(summary['runs'])} rows ({summary['rows_resumed']} resumed), {summary['failed']} failed; "
          f"{summary['workers']} workers, {format_value(summary['wall_time_s'])} s, "
          f"{format_value(rate)} stops/s")
    print(f"  {'cell':<40} {'n':>5} {'slip_mae':>9} {'ratio mean':>10} {'p95':>7} {'worst':>7} "
          f"{'lock max':>8}  ratio vs ndo (95 % CI)")
    for cell in summary["summary"]:
        name = cell_label(cell)
        ratio = cell["stop_ratio"]
        paired = cell["paired_vs_ndo"]
        itself = (paired is not None and paired.get("reference") == f"{cell['controller']}:{cell['gains']}"
                  and cell["information"] == "ecu")
        versus = "" if not paired or paired["mean_difference"] is None or itself else (
            f"{paired['mean_difference']:+.4f} ({paired['ci95_low']:+.4f}, {paired['ci95_high']:+.4f})")
        print(f"  {name:<40} {cell['n']:>5} {format_value(cell['slip_mae']['mean']):>9} "
              f"{format_value(ratio['mean']):>10} {format_value(ratio['p95']):>7} {format_value(ratio['worst']):>7} "
              f"{format_value(cell['longest_lock_s']['worst']):>8}  {versus}")
    print(f"  rows {summary['rows_file']}, scenarios {summary['scenario_folder']}")
