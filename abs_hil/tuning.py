"""``abs-hil tune``: the one tuning protocol, the same for every controller (docs/tuning-protocol.md).

    abs-hil tune CONTROLLER[,CONTROLLER…] [--budget 2000] [--scenarios 20] [--sensors ideal|production]
                 [--workers N] [--scheduler ADDRESS] [--out DIR] [--time-limit S] [--resume]

For each controller: the parameters of ``SPACES`` (3–6 each, with ranges), searched by
scipy's bounded Nelder–Mead from the controller's ``tuned`` preset, every candidate run on
the same ``--scenarios`` scenarios of the ``tuning`` family (common random numbers: the
family's scenarios 0 … N − 1, drawn from its seed) in both slip-target modes, with equal
information (``ecu``) and the ``--sensors`` preset (default ``ideal``), through the sweep engine
(``abs_hil.sweep.runner``: its cluster, its cells, its rows). The objective is

    J = mean over the scenarios of stop distance / ideal (estimate mode)
        + SLIP_WEIGHT · mean of slip_mae (hint mode)

with a stop that errs or does not end within the scenario's duration counted as
stop distance / ideal = FAILED_RATIO. The search ends when the next candidate would exceed
``--budget`` stops (the same for every controller) or when Nelder–Mead converges; the best
candidate seen is the result. DIR/CONTROLLER/evaluations.jsonl holds every candidate
(values, J, its two terms, stops so far, and the protocol it was run under: ``protocol``'s
family spec hash, scenario count, sensors, cell time limit and the ``tuned`` preset's digest,
which ``--resume`` checks before any work; the earlier log is kept aside, ``keep_aside``);
DIR/CONTROLLER/result.json the best, J of the
``tuned`` preset (the first candidate) and the ``family`` preset as Python to paste into
the controller's module.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from abs_common.errors import ConfigError

SLIP_WEIGHT = 1.0
"""J's weight on the hint-mode slip_mae: 0.01 of slip MAE counts as 1 % of stop distance."""
FAILED_RATIO = 3.0
"""stop distance / ideal counted for a stop that errs or does not end within its duration
(the family's duration is 3 × the slowest ideal stop)."""
DEFAULT_BUDGET = 2000
DEFAULT_SCENARIOS = 20
FAMILY = "tuning"
MODES = ("estimate", "hint")
INITIAL_STEP = 0.25
"""The initial simplex's edge in the normalised coordinates (a quarter of each range)."""


@dataclass(frozen=True, slots=True)
class Parameter:
    """One tuned parameter: its key (``pressure.bandwidth`` for the inner loop's), its range
    and whether it is searched on a log scale (a gain spanning decades) or a linear one."""

    key: str
    low: float
    high: float
    log: bool = True

    def to_value(self, u: float) -> float:
        u = min(max(u, 0.0), 1.0)
        if self.log:
            return float(math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low))))
        return float(self.low + u * (self.high - self.low))

    def to_unit(self, value: float) -> float:
        if self.log:
            u = (math.log(value) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        else:
            u = (value - self.low) / (self.high - self.low)
        return min(max(u, 0.0), 1.0)


SPACES: dict[str, tuple[Parameter, ...]] = {
    # k1, k2: the surfaces' gains; ς1, ς2: the observers' (γ1, γ2 stay: only ς·γ shapes the
    # loop, ecu/ndo.py); n1: the delay compensator's leak n1/n2 = 10–100 s⁻¹ (n2 = 70).
    "ndo": (Parameter("k1", 20.0, 600.0), Parameter("k2", 50.0, 3000.0), Parameter("varsigma1", 1.0, 64.0),
            Parameter("varsigma2", 10.0, 1000.0), Parameter("n1", 700.0, 7000.0)),
    # k_s, K, φ and the inner loop (its bandwidth and its reference filter).
    "smc": (Parameter("gain", 20.0, 600.0), Parameter("switching", 0.3, 30.0), Parameter("boundary", 0.005, 0.08),
            Parameter("pressure.bandwidth", 100.0, 1600.0),
            Parameter("pressure.reference_time_constant", 0.001, 0.02)),
    "pi": (Parameter("proportional", 30.0, 750.0), Parameter("integral", 400.0, 40000.0),
           Parameter("pressure.bandwidth", 50.0, 1600.0),
           Parameter("pressure.reference_time_constant", 0.0005, 0.02)),
    # Q = diag(slip_weight, 0, integral_weight) against a fixed R: only Q/R matters.
    "lqr": (Parameter("slip_weight", 1e2, 1e5), Parameter("integral_weight", 4e4, 4e8),
            Parameter("pressure_lag", 0.002, 0.03), Parameter("pressure.bandwidth", 50.0, 1600.0)),
    "rule": (Parameter("decel_threshold", -150.0, -10.0, log=False),
             Parameter("accel_threshold", 5.0, 100.0, log=False),
             Parameter("slip_threshold", 0.05, 0.30, log=False),
             Parameter("dump_fraction", 0.2, 0.9, log=False),
             Parameter("rebuild_fraction", 0.5, 1.1, log=False)),
}
"""The parameters each controller's protocol run searches, with their ranges."""


class _BudgetSpent(Exception):
    """The next candidate would exceed the budget."""


def preset_values(controller: str, gains: str = "tuned") -> dict[str, float]:
    """The values of ``SPACES[controller]``'s keys in preset ``gains``."""
    from ecu.registry import controller_params

    params = controller_params(controller, gains)
    out = {}
    for p in SPACES[controller]:
        head, dot, tail = p.key.partition(".")
        out[p.key] = float(getattr(getattr(params, head), tail) if dot else getattr(params, head))
    return out


def objective(rows: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """J and its terms from a candidate's rows (``stop_ratio`` of the estimate rows, ``slip_mae``
    of the hint rows); a failed or unstopped estimate row counts FAILED_RATIO, a failed hint row
    slip_mae 1."""
    ratios = []
    maes = []
    for row in rows:
        ok = row.get("status") == "ok"
        if row["slip_target"] == "estimate":
            value = row.get("stop_ratio")
            ratios.append(float(value) if ok and value is not None and math.isfinite(value) else FAILED_RATIO)
        else:
            value = row.get("slip_mae")
            maes.append(float(value) if ok and value is not None and math.isfinite(value) else 1.0)
    ratio = float(np.mean(ratios)) if ratios else math.nan
    mae = float(np.mean(maes)) if maes else math.nan
    locks = [float(r["longest_lock_s"]) for r in rows if r.get("status") == "ok" and r.get("longest_lock_s")]
    return {"objective": ratio + SLIP_WEIGHT * mae, "stop_ratio_estimate": ratio, "slip_mae_hint": mae,
            "failed": sum(r.get("status") != "ok" or r.get("stop_ratio") is None for r in rows),
            "longest_lock_s": max(locks) if locks else 0.0}


class Tuner:
    """One controller's protocol run on an open Dask client (``abs_hil.sweep.runner``)."""

    def __init__(self, client: Any, controller: str, texts: Mapping[str, str], context: Mapping[str, Any], *,
                 dt: float, budget: int, time_limit: float, log: Path, sensors: str = "ideal") -> None:
        self.client = client
        self.sensors = sensors
        self.controller = controller
        self.space = SPACES[controller]
        self.texts = dict(texts)
        self.context = dict(context)
        self.dt = dt
        self.budget = budget
        self.time_limit = time_limit
        self.log = log
        self.stops = 0
        self.evaluations: list[dict[str, Any]] = []
        self._cache: dict[tuple[float, ...], float] = {}
        self._earlier: dict[tuple[tuple[str, float], ...], dict[str, Any]] = {}

    def replay(self, records: Sequence[Mapping[str, Any]]) -> None:
        """Candidates an earlier run of the same protocol evaluated (its evaluations.jsonl): the
        search is deterministic, so a rerun asks for them again and gets their records without
        running them (they still count against the budget)."""
        for record in records:
            self._earlier[tuple(sorted(record["values"].items()))] = dict(record)

    @property
    def stops_per_candidate(self) -> int:
        return len(self.texts) * len(MODES)

    def evaluate(self, values: Mapping[str, float]) -> dict[str, Any]:
        """Run one candidate on every scenario in both modes; its record (J, terms, values)."""
        from .sweep.cells import Cell
        from .sweep.runner import run_cells

        if self.stops + self.stops_per_candidate > self.budget:
            raise _BudgetSpent
        items = tuple(sorted(values.items()))
        earlier = self._earlier.get(items)
        if earlier is not None and earlier.get("candidate") == len(self.evaluations):
            self.stops += self.stops_per_candidate
            record = {**earlier, "stops": self.stops, "replayed": True}
        else:
            cells = [Cell(name, self.controller, mode, self.sensors, "ecu", gains="tuned", values=items)
                     for name in self.texts for mode in MODES]
            started = time.perf_counter()
            result = run_cells(self.client, cells, self.texts, self.context, dt=self.dt,
                               time_limit=self.time_limit, priority=1)
            self.stops += len(cells)
            record = {"candidate": len(self.evaluations), "controller": self.controller, "values": dict(values),
                      **protocol(self.context, len(self.texts), self.sensors, self.controller),
                      **objective(result.rows), "stops": self.stops, "wall_time_s": time.perf_counter() - started,
                      "cpu_time_s": sum(r.get("cell_cpu_time_s") or 0.0 for r in result.rows),
                      "errors": sorted({r["error"] for r in result.rows if r.get("error")})[:3]}
        self.evaluations.append(record)
        with open(self.log, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(record) + "\n")
        print(f"  {self.controller} #{record['candidate']:>3}: J = {record['objective']:.5f} (ratio "
              f"{record['stop_ratio_estimate']:.4f}, slip_mae {record['slip_mae_hint']:.5f}, failed "
              f"{record['failed']}), {self.stops}/{self.budget} stops, {record['wall_time_s']:.0f} s", flush=True)
        return record

    def _f(self, u: np.ndarray) -> float:
        key = tuple(round(float(x), 6) for x in u)
        if key in self._cache:
            return self._cache[key]
        values = {p.key: p.to_value(float(x)) for p, x in zip(self.space, u, strict=True)}
        value = float(self.evaluate(values)["objective"])
        self._cache[key] = value
        return value

    def run(self) -> dict[str, Any]:
        """The search; the best candidate, the ``tuned`` preset's J and the run's figures."""
        from scipy.optimize import minimize

        started = time.perf_counter()
        start = preset_values(self.controller)
        first = self.evaluate(start)                       # the tuned preset itself, exactly
        u0 = np.array([p.to_unit(start[p.key]) for p in self.space])
        self._cache[tuple(round(float(x), 6) for x in u0)] = first["objective"]
        simplex = [u0]
        for i in range(len(self.space)):
            vertex = u0.copy()
            vertex[i] = vertex[i] + INITIAL_STEP if vertex[i] + INITIAL_STEP <= 1.0 else vertex[i] - INITIAL_STEP
            simplex.append(vertex)
        converged = False
        try:
            res = minimize(self._f, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(self.space),
                           options={"initial_simplex": np.array(simplex), "maxfev": 10 ** 6, "xatol": 1e-3,
                                    "fatol": 1e-4, "adaptive": True})
            converged = bool(res.success)
        except _BudgetSpent:
            pass
        best = min(self.evaluations, key=lambda r: r["objective"])
        return {"controller": self.controller, "space": [_space_dict(p) for p in self.space],
                "method": "scipy.optimize.minimize Nelder-Mead (bounded, adaptive), normalised coordinates",
                "budget": self.budget, "stops": self.stops, "candidates": len(self.evaluations),
                "converged": converged, "tuned": first, "best": best,
                "improvement": first["objective"] - best["objective"],
                "wall_time_s": time.perf_counter() - started,
                "cpu_time_s": sum(r["cpu_time_s"] for r in self.evaluations),
                "preset": preset_text(self.controller, best["values"])}


def protocol(context: Mapping[str, Any], scenarios: int, sensors: str, controller: str) -> dict[str, Any]:
    """What a candidate's J depends on besides its values: the family's spec hash, the number
    of scenarios, the sensor preset, a cell's time limit (a stop over it counts as failed)
    and the values of the ``tuned`` preset the candidates change (``base_digest``,
    ``ecu.registry.preset_digest``: its fields outside the search space act too). Each
    evaluation record carries them."""
    from ecu.registry import preset_digest

    return {"spec_hash": context["spec_hash"], "scenarios": scenarios, "sensors": sensors,
            "time_limit_s": context["time_limit_s"], "base_digest": preset_digest(controller, "tuned")}


def earlier_records(log: Path, expected: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The evaluation records of an earlier run in ``log``, checked to come from the same
    protocol (``expected``: ``protocol``'s keys). A last line cut short (a run killed while
    writing it) is dropped.

    Raises:
        ConfigError: a line other than the last is not a record, or a record was run under
            another protocol (or before records said which).
    """
    from .sweep.rows import read_json_lines

    records = []
    for number, record in read_json_lines(log, "a JSON evaluation record"):
        theirs = {key: record.get(key) for key in expected} if isinstance(record, dict) else None
        if theirs != dict(expected):
            raise ConfigError("--resume", f"evaluations run under {dict(expected)}, but {log}:{number} was run "
                              f"under {theirs}: give another --out")
        records.append(record)
    return records


def keep_aside(log: Path) -> Path:
    """Move an earlier run's log out of the way before a resumed run writes its own (the
    records it replays are written again; any it does not are kept here): the first free
    ``evaluations.before-resume-K.jsonl`` beside it."""
    k = 1
    while (kept := log.with_name(f"{log.stem}.before-resume-{k}{log.suffix}")).exists():
        k += 1
    log.replace(kept)
    return kept


def preset_text(controller: str, values: Mapping[str, float]) -> str:
    """The ``family`` preset as Python for the controller's module (4 significant digits)."""
    plain = {k: v for k, v in values.items() if "." not in k}
    nested = {k.partition(".")[2]: v for k, v in values.items() if "." in k}
    args = ", ".join(f"{k}={float(f'{v:.4g}')!r}" for k, v in plain.items())
    if nested:
        inner = ", ".join(f"{k}={float(f'{v:.4g}')!r}" for k, v in nested.items())
        args += f", pressure=replace(TUNED.pressure, {inner})"
    return f"FAMILY = replace(TUNED, {args})"


def _space_dict(p: Parameter) -> dict[str, Any]:
    return {"key": p.key, "low": p.low, "high": p.high, "log": p.log}


# --------------------------------------------------------------------------- command line

def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tune`` (for abs_hil.cli.COMMANDS)."""
    p = sub.add_parser("tune", help="the tuning protocol on the tuning family (docs/tuning-protocol.md)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("controllers", help=f"comma-separated controllers from {', '.join(SPACES)}")
    p.add_argument("--budget", type=int, default=DEFAULT_BUDGET,
                   help=f"stops per controller (default {DEFAULT_BUDGET})")
    p.add_argument("--scenarios", type=int, default=DEFAULT_SCENARIOS,
                   help=f"tuning-family scenarios every candidate runs, in both modes (default {DEFAULT_SCENARIOS})")
    p.add_argument("--sensors", default="ideal", help="the sensor preset every candidate runs (default ideal)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler (default an embedded LocalCluster)")
    p.add_argument("--workers", type=int, metavar="N", help="LocalCluster worker processes (default one per core)")
    p.add_argument("--out", metavar="DIR", default="out/tuning", help="where the logs go (default out/tuning)")
    p.add_argument("--time-limit", type=float, default=300.0, metavar="S", help="a cell's time limit, s")
    p.add_argument("--resume", action="store_true",
                   help="take the candidates an earlier run in --out evaluated from its evaluations.jsonl instead "
                        "of running them again (the search is deterministic; a smaller --budget cuts it short)")
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    from plant_sim.family import draw_scenarios, load_family, scenario_file_name
    from plant_sim.scenario import write_scenario

    from abs_common.frames import SENSOR_PRESETS
    from abs_common.process import write_json

    from .sweep.provenance import project_identity
    from .sweep.runner import open_client, warm_up

    controllers = [c.strip() for c in args.controllers.split(",")]
    if not controllers or any(c not in SPACES for c in controllers) or len(set(controllers)) != len(controllers):
        raise ConfigError("controllers", f"comma-separated names from {', '.join(SPACES)}, each once",
                          args.controllers)
    if not 1 <= args.scenarios <= 1000:
        raise ConfigError("--scenarios", "an integer in [1, 1000]", args.scenarios)
    if not 2 * args.scenarios <= args.budget <= 10 ** 6:
        raise ConfigError("--budget", f"an integer in [{2 * args.scenarios}, 1000000] (one candidate's stops "
                          "at least)", args.budget)
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise ConfigError("--workers", "an integer in [1, 1024]", args.workers)
    if not (math.isfinite(args.time_limit) and 0.0 < args.time_limit <= 86_400.0):
        raise ConfigError("--time-limit", "a number of seconds in (0, 86400]", args.time_limit)
    if args.sensors not in SENSOR_PRESETS:
        raise ConfigError("--sensors", f"one of {', '.join(SENSOR_PRESETS)}", args.sensors)
    spec = load_family(FAMILY)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", "a folder (or a path to make one at)", str(out))
    identity = project_identity()
    context = {"dt": spec.dt, "time_limit_s": args.time_limit, "family": spec.name, "spec_hash": spec.digest,
               "seed": spec.seed, **identity}
    earlier: dict[str, list[dict[str, Any]]] = {}
    for controller in controllers:
        log = out / controller / "evaluations.jsonl"
        if log.exists() and log.stat().st_size > 0:
            if not args.resume:
                raise ConfigError("--out", f"a folder without an earlier tuning of {controller} ({log} exists): "
                                  "give --resume to replay it, or another --out", str(out))
            earlier[controller] = earlier_records(log, protocol(context, args.scenarios, args.sensors, controller))
    folder = out / "scenarios"
    folder.mkdir(parents=True, exist_ok=True)
    texts = {}
    for scenario in draw_scenarios(spec, args.scenarios):
        path = write_scenario(scenario, folder / scenario_file_name(scenario))
        texts[path.name] = path.read_text(encoding="utf-8")
    print(f"abs-hil tune: {', '.join(controllers)} on {args.scenarios} scenarios of {spec.name} (spec "
          f"{spec.digest}, seed {spec.seed}) × {len(MODES)} modes, {args.sensors} sensors, budget "
          f"{args.budget} stops each", flush=True)
    with open_client(args.scheduler, args.workers) as client:
        warm_up(client)
        for controller in controllers:
            folder = out / controller
            folder.mkdir(parents=True, exist_ok=True)
            log = folder / "evaluations.jsonl"
            if controller in earlier:
                kept = keep_aside(log)
                print(f"  {controller}: the earlier records are kept in {kept}; those the search asks for again "
                      "are replayed", flush=True)
            log.write_text("")
            tuner = Tuner(client, controller, texts, context, dt=spec.dt, budget=args.budget,
                          time_limit=args.time_limit, log=log, sensors=args.sensors)
            tuner.replay(earlier.get(controller, []))
            result = tuner.run()
            result.update(family=spec.name, spec_hash=spec.digest, seed=spec.seed, scenarios=args.scenarios,
                          sensors=args.sensors, slip_weight=SLIP_WEIGHT, failed_ratio=FAILED_RATIO,
                          provenance=identity)
            write_json(folder / "result.json", result)
            print(f"abs-hil tune: {controller}: J {result['tuned']['objective']:.5f} (tuned) → "
                  f"{result['best']['objective']:.5f} (#{result['best']['candidate']}), {result['stops']} stops, "
                  f"{result['wall_time_s']:.0f} s\n  {result['preset']}", flush=True)
    return 0


if __name__ == "__main__":
    from .cli import main

    sys.exit(main(["tune", *sys.argv[1:]]))
