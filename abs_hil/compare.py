"""``abs-hil compare``: every controller on every scenario, with the acceptance tests.

    abs-hil compare SCENARIO... [--controllers ndo,rule,smc,pi,lqr] [--slip-target hint,estimate]
                    [--oracle] [--json FILE] [--markdown FILE] [--plot FILE] [--no-acceptance] [-i IFACE …]

Every controller gets what the ECU process receives (``information = "ecu"``: the sensor
frames, the bench's slip target in hint mode, the same estimators; no surface code, no
friction curve). ``--oracle`` adds smc, pi and lqr with the true surface's Pacejka curve by
the hint (``information = "oracle"``, offline, hint mode only: in estimate mode the core
makes every controller ignore the hint), labelled "(oracle)" in every table and plot and by
``information`` in every JSON row. A controller is NAME or NAME:PRESET
(``ndo:paper``, ``smc:family``; ``ecu.registry``).

For each (scenario, controller, slip-target mode) one stop: slip MAE, stopping distance
and time, wheel lock, d_m; for each scenario the locked-wheel and the friction-peak ideal
references (``abs_hil.acceptance``); for each (controller, mode) the R13-H adhesion
utilisation ε on snow, wet, dry and ice and the four friction-jump tests. Offline by
default; with ``-i`` (python-can's bus flags) or ``--transport`` the controller runs
in the ECU process over the bus (``abs_hil.rig.run_on_bus``). The k_M sweeps and the
references are offline in both cases (they do not involve the ECU).

The JSON holds ``results`` (one object per scenario × controller × mode: scenario,
controller, gains, information, slip_target, slip_mae, stop_distance_m, stop_time_s, wheel_lock_s,
adhesion_utilisation {surface: {...}}, references {...}), ``references`` per scenario,
``jump_tests``, ``peak_braking`` (k_M per surface), ``paper_table4`` and ``targets``.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from abs_common.errors import ConfigError
from abs_common.params import PAPER_DELAY
from plant_sim.scenario import Scenario, add_sensors_argument, load_scenario, write_scenario

from . import acceptance as acc
from .report import format_value

DEFAULT_CONTROLLERS = ("ndo", "rule", "smc", "pi", "lqr")
DEFAULT_MODES = ("hint", "estimate")
JUMP_SCENARIOS = ("jump-dry-snow", "jump-snow-dry", "jump-wet-ice", "jump-ice-wet")

PAPER_TABLE4 = {
    "ndo": {"label": "Proposed (NDO)", "slip_mae": 0.0112},
    "smc": {"label": "SMC with input delay [16]", "slip_mae": 0.0350},
    "lqr": {"label": "LQR, linearised hierarchical model, known friction [31]", "slip_mae": 0.0289},
}
"""The paper's Table 4 (mean absolute slip error on its scenario), by our controller names."""

PLOT_COLUMNS = ("time", "slip", "slip_target", "vehicle_speed", "wheel_speed_target")


# --------------------------------------------------------------------------- runners

@dataclass
class RunRecord:
    """What the comparison keeps of one stop: the metrics and a few trace columns."""

    scenario: str
    controller: str
    slip_target: str
    metrics: Any
    trace: dict[str, np.ndarray]
    wall_time_s: float
    transport: str = "offline"
    gains: str = "tuned"
    information: str = "ecu"

    @property
    def entry(self) -> tuple[str, str, str]:
        return (self.controller, self.gains, self.information)


Runner = Callable[..., RunRecord]
"""(scenario, controller spec NAME[:PRESET], slip-target mode, dt, information=…) → RunRecord."""


def label(controller: str, gains: str = "tuned", information: str = "ecu") -> str:
    """How the tables name a controller: ``smc``, ``smc:family``, ``smc (oracle)``."""
    from ecu.registry import information_label

    text = controller if gains == "tuned" else f"{controller}:{gains}"
    return text + information_label(information)


def offline_runner(scenario: Scenario, controller: str, mode: str, dt: float, information: str = "ecu") -> RunRecord:
    """One stop with ``run_offline``; the controller is told the scenario's delay."""
    from ecu.registry import split_spec

    from .sim import offline_ecu, run_offline

    name, gains = split_spec(controller)
    ctl = offline_ecu(scenario, dt, controller=name, gains=gains, slip_target=mode, information=information)
    started = time.perf_counter()
    result = run_offline(scenario, ctl, dt)
    wall = time.perf_counter() - started
    trace = {column: np.asarray(result.trace[column]) for column in PLOT_COLUMNS if column in result.trace.columns}
    # The slip target the controller actually used (the estimate in ``estimate`` mode), from
    # its diagnostics: ω_target = (1 − λ*)·v/Φ.
    with np.errstate(invalid="ignore", divide="ignore"):
        used = 1.0 - scenario.plant.params.wheel_radius * trace["wheel_speed_target"] / trace["vehicle_speed"]
    trace["slip_target_used"] = used
    for column in ("slip", "distance", "surface_code"):
        trace[column] = np.asarray(result.trace[column])
    return RunRecord(scenario.name, name, mode, result.metrics, trace, wall, gains=gains, information=information)


class BusRunner:
    """Stops over the bus with ``abs_hil.rig.run_on_bus``: each scenario is written to a TOML
    file in ``workdir`` (``plant_sim.scenario.write_scenario``: it loads back equal, known
    surfaces keep their codes, ``[plant]`` overrides are kept) for the plant process."""

    def __init__(self, transport: Any, workdir: Path) -> None:
        self.transport = transport
        self.workdir = workdir
        self._written = 0

    def scenario_file(self, scenario: Scenario) -> Path:
        """The scenario as a new file in ``workdir`` (written even if it came from a file:
        what runs is the scenario in memory)."""
        self._written += 1
        safe = re.sub(r"[^A-Za-z0-9._-]", "_", scenario.name)
        return write_scenario(scenario, self.workdir / f"{self._written:03d}-{safe}.toml")

    def __call__(self, scenario: Scenario, controller: str, mode: str, dt: float,
                 information: str = "ecu") -> RunRecord:
        from ecu.registry import split_spec

        from .rig import run_on_bus

        if information != "ecu":
            raise ConfigError("--oracle", "an offline comparison (the ECU process never receives the surface's "
                              "friction curve)")
        name, gains = split_spec(controller)
        path = self.scenario_file(scenario)
        started = time.perf_counter()
        rig = run_on_bus(str(path), transport=self.transport, dt=dt, controller=name, gains=gains, slip_target=mode)
        wall = time.perf_counter() - started
        trace = {k: np.asarray(v) for k, v in rig.trace.items() if k in
                 ("time", "slip", "slip_target", "vehicle_speed", "distance", "surface_code")}
        return RunRecord(scenario.name, name, mode, rig.metrics, trace, wall, transport=rig.transport.kind,
                         gains=gains)


# --------------------------------------------------------------------------- the comparison

@dataclass
class Comparison:
    """Everything ``compare`` measured; ``as_dict`` is the JSON."""

    dt: float
    transport: str
    scenarios: list[str]
    controllers: list[str]
    modes: list[str]
    runs: list[RunRecord] = field(default_factory=list)
    references: dict[str, dict[str, Any]] = field(default_factory=dict)
    peaks: dict[str, acc.PeakBraking] = field(default_factory=dict)
    adhesion: dict[tuple[str, str, str, str], dict[str, acc.AdhesionResult]] = field(default_factory=dict)
    jumps: dict[tuple[str, str, str, str], list[acc.JumpResult]] = field(default_factory=dict)
    wall_time_s: float = math.nan
    oracle: bool = False
    entries: list[tuple[str, str, str]] = field(default_factory=list)
    """(controller, gains, information) in the order run; the adhesion and jump keys add the mode."""

    # -- JSON ----------------------------------------------------------------------------
    def result_rows(self) -> list[dict[str, Any]]:
        rows = []
        for run in self.runs:
            m = run.metrics
            ref = self.references.get(run.scenario, {})
            adhesion = self.adhesion.get((*run.entry, run.slip_target), {})
            row = {
                "scenario": run.scenario,
                "controller": run.controller,
                "gains": run.gains,
                "information": run.information,
                "slip_target": run.slip_target,
                "slip_mae": m.slip_mae,
                "slip_mae_settled": m.slip_mae_settled,
                "slip_mae_vs_own_target": _own_target_mae(run),
                "stop_distance_m": m.stop_distance_m,
                "stop_time_s": m.stop_time_s,
                "stop_distance_vs_ideal": (m.stop_distance_m / ref["ideal_stop_distance_m"]
                                           if ref.get("ideal_stop_distance_m") else math.nan),
                "mfdd": acc.run_mfdd(run.trace),
                "wheel_lock_s": m.wheel_lock_s,
                "longest_lock_s": m.longest_lock_s,
                "max_slip": m.max_slip,
                "vehicle_stopped": m.vehicle_stopped,
                "wall_time_s": run.wall_time_s,
                "transport": run.transport,
                "adhesion_utilisation": {s: r.as_dict() for s, r in adhesion.items()},
                "jump_tests": [j.as_dict() for j in self.jumps.get((*run.entry, run.slip_target), [])],
                "references": ref,
            }
            rows.append(row)
        return rows

    def targets(self) -> dict[str, Any]:
        """The project's targets, evaluated on what was measured (absent where not measured):
        on the paper scenario (hint) the NDO's slip MAE at least 60 % below the best equal-information
        baseline's (oracle rows do not count); per controller in ``estimate`` mode, stop distance
        ≤ 1.05 × the ideal, ε ≥ 0.90 on every surface, and the jump tests with no lock at all and
        with no lock over ``LOCK_LIMIT_S``."""
        out: dict[str, Any] = {}
        paper = [r for r in self.runs if r.scenario == "paper" and r.slip_target == "hint" and r.information == "ecu"]
        ndo = next((r for r in paper if r.controller == "ndo"), None)
        baselines = [r for r in paper if r.controller != "ndo"]
        if ndo is not None and baselines:
            best = min(baselines, key=lambda r: r.metrics.slip_mae)
            reduction = 1.0 - ndo.metrics.slip_mae / best.metrics.slip_mae
            out["ndo_slip_mae_reduction_vs_best_baseline"] = {
                "required": 0.60, "measured": reduction, "best_baseline": label(*best.entry),
                "best_baseline_slip_mae": best.metrics.slip_mae, "ndo_slip_mae": ndo.metrics.slip_mae,
                "met": bool(reduction >= 0.60)}
        for item in self.entries:
            key = (*item, "estimate")
            entry: dict[str, Any] = {}
            ratios = {}
            for run in self.runs:
                if run.entry == item and run.slip_target == "estimate":
                    ideal = self.references.get(run.scenario, {}).get("ideal_stop_distance_m")
                    if ideal:
                        ratios[run.scenario] = run.metrics.stop_distance_m / ideal
            if ratios:
                entry["stop_distance_vs_ideal"] = {"required_max": 1.05, "measured": ratios,
                                                   "met": bool(all(r <= 1.05 for r in ratios.values()))}
            if key in self.adhesion:
                eps = {s: r.epsilon for s, r in self.adhesion[key].items()}
                entry["epsilon"] = {"required_min": 0.90, "measured": eps,
                                    "met": bool(all(e >= 0.90 for e in eps.values()))}
            if key in self.jumps:
                locks = {j.scenario: j.longest_lock_s for j in self.jumps[key]}
                entry["jump_no_lock"] = {"required": "no lock at all (slip > 0.9 above 15 km/h)",
                                         "measured_longest_s": locks,
                                         "met": bool(all(v == 0.0 for v in locks.values()))}
                entry["jump_lock_r13"] = {"required_max_s": acc.LOCK_LIMIT_S, "measured_longest_s": locks,
                                          "met": bool(all(v <= acc.LOCK_LIMIT_S for v in locks.values()))}
            if entry:
                out[f"{label(*item)}_estimate"] = entry
        return out

    def as_dict(self) -> dict[str, Any]:
        return {
            "dt": self.dt,
            "transport": self.transport,
            "scenarios": self.scenarios,
            "controllers": self.controllers,
            "oracle": self.oracle,
            "slip_target_modes": self.modes,
            "results": self.result_rows(),
            "references": self.references,
            "peak_braking": {s: p.as_dict() for s, p in self.peaks.items()},
            "jump_tests": [{"controller": c, "gains": g, "information": i, "slip_target": m, **j.as_dict()}
                           for (c, g, i, m), items in self.jumps.items() for j in items],
            "paper_table4": PAPER_TABLE4,
            "targets": self.targets(),
            "wall_time_s": self.wall_time_s,
        }


def _own_target_mae(run: RunRecord) -> float:
    used = run.trace.get("slip_target_used")
    if used is None:
        return math.nan
    err = np.abs(run.trace["slip"] - used)
    err = err[np.isfinite(err)]
    return float(err.mean()) if err.size else math.nan


class _Judged:
    """A RunRecord seen as the acceptance functions expect (``trace`` and ``metrics``)."""

    def __init__(self, run: RunRecord) -> None:
        self.trace = run.trace
        self.metrics = run.metrics


def compare(scenarios: Sequence[Scenario], controllers: Sequence[str] = DEFAULT_CONTROLLERS,
            modes: Sequence[str] = DEFAULT_MODES, *, dt: float = 1e-3, acceptance: bool = True,
            runner: Runner = offline_runner, transport: str = "offline",
            progress: Callable[[str], None] | None = None, peak_cache: acc.PeakCache | None = None,
            oracle: bool = False, sensors: str | None = None) -> Comparison:
    """Run every controller (NAME or NAME:PRESET) in every mode on every scenario, plus
    (``acceptance``) the R13-H adhesion stops and the jump tests for each (controller, mode);
    all with information ``ecu``, and (``oracle``) smc, pi and lqr again with ``oracle``.
    ``sensors``: the preset of the adhesion stops and the jump tests (None: the ideal one,
    as they are written); the k_M reference sweeps stay ideal (they run no ECU).

    Raises:
        ConfigError: an unknown controller, preset or mode.
    """
    from ecu.registry import FACTORIES, oracle_runs, split_spec
    from ecu.slip_estimator import SLIP_TARGET_MODES

    entries: list[tuple[str, str, str]] = []
    specs: dict[tuple[str, str], str] = {}
    for c in controllers:
        if c.partition(":")[0] not in FACTORIES:
            raise ConfigError("controllers", f"names from {', '.join(FACTORIES)}", c)
        name, gains = split_spec(c)
        specs[(name, gains)] = f"{name}:{gains}"
        entries.append((name, gains, "ecu"))
    if oracle:
        entries += [(name, gains, "oracle") for name, gains, _ in list(entries)
                    if any(oracle_runs(name, m) for m in modes)]
    for m in modes:
        if m not in SLIP_TARGET_MODES:
            raise ConfigError("slip_target", f"names from {', '.join(SLIP_TARGET_MODES)}", m)
    say = progress or (lambda text: None)
    started = time.perf_counter()
    out = Comparison(dt, transport, [s.name for s in scenarios], list(controllers), list(modes), oracle=oracle,
                     entries=entries)
    for scenario in scenarios:
        locked = acc.locked_wheel_stop(scenario, dt=dt)
        ideal = acc.ideal_stop(scenario)
        out.references[scenario.name] = {
            "locked_stop_distance_m": locked.stop_distance_m, "locked_stop_time_s": locked.stop_time_s,
            "locked_mfdd": locked.mfdd, "ideal_stop_distance_m": ideal.stop_distance_m,
            "ideal_stop_time_s": ideal.stop_time_s, "ideal_mfdd": ideal.mfdd,
            "ideal_method": "analytic v' = -mu_peak(surface(t))*g*cos(grade) - g*sin(grade), from the onset"}
        for name, gains, info in entries:
            for mode in modes:
                if info == "oracle" and not oracle_runs(name, mode):
                    continue
                say(f"{scenario.name}: {label(name, gains, info)} ({mode})")
                out.runs.append(runner(scenario, specs[(name, gains)], mode, dt, information=info))
    if acceptance:
        cache = peak_cache or acc.PeakCache()
        delay = PAPER_DELAY
        for surface in acc.ADHESION_SURFACES:
            say(f"k_M sweep: {surface}")
            out.peaks[surface] = cache.get(surface, delay=delay, dt=dt)
        jump_scenarios = [load_scenario(name).with_sensors(sensors) for name in JUMP_SCENARIOS]
        for name, gains, info in entries:
            spec, shown = specs[(name, gains)], label(name, gains, info)
            for mode in modes:
                if info == "oracle" and not oracle_runs(name, mode):
                    continue
                results: dict[str, acc.AdhesionResult] = {}
                for surface in acc.ADHESION_SURFACES:
                    say(f"adhesion {surface}: {shown} ({mode})")
                    stop = acc.adhesion_scenario(surface, delay=delay).with_sensors(sensors)
                    run = runner(stop, spec, mode, dt, information=info)
                    results[surface] = acc.judge_adhesion(_Judged(run), out.peaks[surface])
                out.adhesion[(name, gains, info, mode)] = results
                jumps = []
                for js in jump_scenarios:
                    say(f"{js.name}: {shown} ({mode})")
                    run = runner(js, spec, mode, dt, information=info)
                    jumps.append(acc.jump_test(None, js, out.peaks, dt=dt, result=_Judged(run)))
                out.jumps[(name, gains, info, mode)] = jumps
    out.wall_time_s = time.perf_counter() - started
    return out


# --------------------------------------------------------------------------- Markdown

def markdown(comp: Comparison) -> str:
    """The comparison as Markdown tables."""
    lines: list[str] = [f"# Controller comparison ({comp.transport}, dt = {comp.dt * 1e3:g} ms)", ""]
    paper_runs = {(r.entry, r.slip_target): r for r in comp.runs if r.scenario == "paper"}
    if paper_runs:
        lines += ["## Paper scenario: slip MAE beside the paper's Table 4", "",
                  "| controller | slip target | slip MAE (measured) | paper Table 4 |",
                  "|---|---|---|---|"]
        for (entry, m), run in paper_runs.items():
            paper = PAPER_TABLE4.get(entry[0], {}).get("slip_mae") if m == "hint" else None
            lines.append(f"| {label(*entry)} | {m} | {format_value(run.metrics.slip_mae)} | {format_value(paper)} |")
        lines.append("")
    lines += ["## Stops", "",
              "| scenario | controller | slip target | slip MAE | stop distance, m | × ideal | stop time, s "
              "| d_m, m/s² | longest lock, s |",
              "|---|---|---|---|---|---|---|---|---|"]
    for row in comp.result_rows():
        lines.append(f"| {row['scenario']} | {label(row['controller'], row['gains'], row['information'])} "
                     f"| {row['slip_target']} "
                     f"| {format_value(row['slip_mae'])} | {format_value(row['stop_distance_m'], 5)} "
                     f"| {format_value(row['stop_distance_vs_ideal'], 4)} | {format_value(row['stop_time_s'])} "
                     f"| {format_value(row['mfdd'])} | {format_value(row['longest_lock_s'])} |")
    lines += ["", "References (same plant): locked wheel = base braking from the brake onset (t = 0); ideal = "
              "analytic stop at each surface's friction peak.", "",
              "| scenario | locked, m | ideal, m | locked d_m | ideal d_m |",
              "|---|---|---|---|---|"]
    for name, ref in comp.references.items():
        lines.append(f"| {name} | {format_value(ref['locked_stop_distance_m'], 5)} "
                     f"| {format_value(ref['ideal_stop_distance_m'], 5)} "
                     f"| {format_value(ref['locked_mfdd'])} | {format_value(ref['ideal_mfdd'])} |")
    if comp.adhesion:
        surfaces = list(acc.ADHESION_SURFACES)
        lines += ["", "## R13-H adhesion utilisation ε = z_AL/k_M (required ≥ 0.75)", "",
                  "k_M (constant-pressure sweep): "
                  + ", ".join(f"{s} {format_value(comp.peaks[s].k, 3)}" for s in surfaces if s in comp.peaks), "",
                  "| controller | slip target | " + " | ".join(surfaces) + " |",
                  "|---|---|" + "---|" * len(surfaces)]
        for (c, g, i, m), res in comp.adhesion.items():
            cells = []
            for s in surfaces:
                r = res.get(s)
                cells.append("—" if r is None else f"{format_value(r.epsilon, 3)}{'' if r.passed else ' ✗'}")
            lines.append(f"| {label(c, g, i)} | {m} | " + " | ".join(cells) + " |")
    if comp.jumps:
        lines += ["", "## Friction jumps at ≈ 50 km/h (no lock > 50 ms above 15 km/h)", "",
                  "| controller | slip target | jump | longest lock, s | time to 0.9·k_H·g, s "
                  "| mean decel 0.5 s after, m/s² |",
                  "|---|---|---|---|---|---|"]
        for (c, g, i, m), items in comp.jumps.items():
            for j in items:
                lines.append(f"| {label(c, g, i)} | {m} | {j.scenario} ({j.direction}) "
                             f"| {format_value(j.longest_lock_s)}{'' if j.passed else ' ✗'} "
                             f"| {format_value(j.time_to_high_decel_s)} | {format_value(j.mean_decel_after)} |")
    targets = comp.targets()
    if targets:
        lines += ["", "## Targets", ""]
        for key, value in targets.items():
            lines.append(f"- **{key}**: {_target_text(value)}")
    lines.append("")
    return "\n".join(lines)


def _target_text(value: Mapping[str, Any]) -> str:
    if "met" in value:
        shown = {k: v for k, v in value.items() if k != "met"}
        return f"{'met' if value['met'] else 'NOT met'} ({_short(shown)})"
    return "; ".join(f"{k}: {_target_text(v)}" for k, v in value.items())


def _short(value: Any) -> str:
    if isinstance(value, Mapping):
        return ", ".join(f"{k} {_short(v)}" for k, v in value.items())
    return format_value(value) if isinstance(value, float) else str(value)


# --------------------------------------------------------------------------- plot

def plot_comparison(comp: Comparison, path: str | Path) -> Path:
    """Slip traces of every controller on each scenario (the paper's Figure 5), one row per
    scenario, one column per slip-target mode, with the paper's λ_opt and (estimate) the
    estimated target."""
    from .plot import _pyplot

    plt = _pyplot()
    scenarios = comp.scenarios
    modes = comp.modes
    fig, axes = plt.subplots(len(scenarios), len(modes), figsize=(7 * len(modes), 3.6 * len(scenarios)),
                             squeeze=False, sharex="row")
    for i, name in enumerate(scenarios):
        for j, mode in enumerate(modes):
            ax = axes[i][j]
            shown_target = False
            for run in comp.runs:
                if run.scenario != name or run.slip_target != mode:
                    continue
                t = run.trace["time"]
                line, = ax.plot(t, run.trace["slip"], lw=0.9, label=f"{label(*run.entry)} "
                                f"(MAE {run.metrics.slip_mae:.4f})")
                if mode == "estimate" and "slip_target_used" in run.trace:
                    ax.plot(t, run.trace["slip_target_used"], lw=0.6, ls="--", color=line.get_color(), alpha=0.7)
                if not shown_target:
                    ax.plot(t, run.trace["slip_target"], "k--", lw=1.0, label="λ_opt (paper's table)")
                    shown_target = True
            ax.set_title(f"{name}: slip, slip target = {mode}")
            ax.set_ylim(-0.02, 0.6)
            ax.set_ylabel("slip λ")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
            if i == len(scenarios) - 1:
                ax.set_xlabel("time, s")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# --------------------------------------------------------------------------- CLI

def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``compare`` (for abs_hil.cli.COMMANDS)."""
    from abs_common.bus import add_bus_arguments

    p = sub.add_parser("compare", help="run every controller on every scenario, with the acceptance tests",
                       description="Compare controllers: slip MAE, stopping distance, R13-H adhesion utilisation "
                                   "per surface and friction-jump tests, with the paper's Table 4 beside them. "
                                   "Offline by default; over the bus with -i (python-can's flags) or --transport.")
    p.add_argument("scenario", nargs="+", help="scenario TOML files or names of shipped ones (paper, …)")
    p.add_argument("--controllers", default=",".join(DEFAULT_CONTROLLERS),
                   help=f"comma-separated controllers (default {','.join(DEFAULT_CONTROLLERS)})")
    p.add_argument("--slip-target", default=",".join(DEFAULT_MODES), dest="slip_target",
                   help="comma-separated slip-target modes: hint (the bench's, the paper's table), estimate "
                        "(online, no hint); default both")
    p.add_argument("--oracle", action="store_true",
                   help="also smc, pi and lqr with the true surface's friction curve by the hint (information = "
                        "oracle; offline only), labelled (oracle)")
    p.add_argument("--dt", type=float, default=1e-3, help="control step, s (default 0.001)")
    p.add_argument("--no-acceptance", action="store_true",
                   help="skip the R13-H adhesion stops and the jump tests (only the given scenarios)")
    p.add_argument("--json", metavar="FILE", help="write everything as JSON")
    p.add_argument("--markdown", metavar="FILE", help="write the tables as Markdown")
    p.add_argument("--plot", metavar="FILE", help="write the slip traces (the paper's Figure 5) as PNG")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    add_sensors_argument(p)        # the named scenarios, the adhesion stops and the jump tests
    add_bus_arguments(p)
    p.add_argument("--transport", choices=("socketcan", "remote", "virtual"),
                   help="run over the embedded bus transport (as abs-hil run)")
    p.set_defaults(func=cmd_compare)


def _split(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def cmd_compare(args: argparse.Namespace) -> int:
    """The ``compare`` handler. Raises ConfigError / AbsHilError (the CLI prints them)."""
    from abs_common.bus import bus_config_from_namespace
    from abs_common.process import write_json

    if not 0.0 < args.dt <= 0.02:
        raise ConfigError("--dt", "a step in (0, 0.02] s", args.dt)
    scenarios = [load_scenario(s).with_sensors(args.sensors) for s in args.scenario]
    controllers = _split(args.controllers)
    modes = _split(args.slip_target)
    progress = None if args.quiet else (lambda text: print(f"  {text}", file=sys.stderr, flush=True))
    explicit = bus_config_from_namespace(args)
    if args.oracle and (explicit or args.transport):
        raise ConfigError("--oracle", "an offline comparison (the ECU process never receives the surface's "
                          "friction curve): leave out -i/--transport")
    if explicit or args.transport:
        import tempfile

        from .rig import open_transport

        with tempfile.TemporaryDirectory(prefix="abs-hil-compare-") as tmp, \
                open_transport(explicit, prefer=args.transport) as transport:
            print(f"abs-hil compare: transport {transport.kind}: {transport.description}", flush=True)
            comp = compare(scenarios, controllers, modes, dt=args.dt, acceptance=not args.no_acceptance,
                           runner=BusRunner(transport, Path(tmp)), transport=transport.kind, progress=progress,
                           sensors=args.sensors)
    else:
        comp = compare(scenarios, controllers, modes, dt=args.dt, acceptance=not args.no_acceptance,
                       progress=progress, oracle=args.oracle, sensors=args.sensors)
    text = markdown(comp)
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text)
    if args.json:
        write_json(args.json, comp.as_dict())
    if args.plot:
        plot_comparison(comp, args.plot)
    return 0


if __name__ == "__main__":
    from .cli import main

    sys.exit(main(["compare", *sys.argv[1:]]))
