"""Where a difference comes from: a sweep's paired differences to a reference cell, by scenario
condition (the tables of docs/baselines.md and docs/ablation.md).

    python -m abs_hil.sweep.breakdown DIR [--reference ndo:family] [--markdown FILE]

reads DIR/rows.jsonl and DIR/scenarios/*.toml and prints, per (controller:gains, slip_target,
information) cell, the mean, p95 and worst of stop_ratio, slip_mae and longest_lock_s, the
paired difference of stop_ratio and slip_mae to the reference (same scenarios, same
slip_target and sensors, information ``ecu``) with its 95 % bootstrap interval
(``summary.paired_difference``), and the paired stop_ratio difference by condition: the
lowest peak friction of the scenario, the initial speed, the disturbances' size (d1's Σ|a|
over μ_peak,max·F_z·Φ/J with μ_peak,max = 1.1, d2's over g2 at 4 MPa, on the nominal plant:
one fixed scale for every scenario, whereas plant_sim.family scales each draw by the
scenario's own largest μ_peak) and the number of surfaces.
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from . import rows as rowfile
from .summary import describe, paired_difference

CONDITIONS: dict[str, tuple[tuple[str, float, float], ...]] = {
    "lowest peak μ": (("< 0.3", 0.0, 0.3), ("0.3–0.6", 0.3, 0.6), ("≥ 0.6", 0.6, math.inf)),
    "initial speed": (("< 20 m/s", 0.0, 20.0), ("20–30 m/s", 20.0, 30.0), ("≥ 30 m/s", 30.0, math.inf)),
    "d1 size": (("< 3 %", 0.0, 0.03), ("3–6 %", 0.03, 0.06), ("≥ 6 %", 0.06, math.inf)),
    "d2 size": (("< 5 %", 0.0, 0.05), ("5–10 %", 0.05, 0.10), ("≥ 10 %", 0.10, math.inf)),
    "surfaces": (("1", 1, 1.5), ("2", 1.5, 2.5), ("3–4", 2.5, math.inf)),
}
_KEY = {"lowest peak μ": "peak_friction_min", "initial speed": "initial_speed", "d1 size": "d1_fraction",
        "d2 size": "d2_fraction", "surfaces": "surfaces"}


def scenario_conditions(path: Path) -> dict[str, float]:
    """The drawn scenario's disturbance sizes as fractions of plant_sim.family's references."""
    from abs_common.params import NOMINAL

    data = tomllib.loads(path.read_text(encoding="utf-8"))
    m = NOMINAL
    d1_ref = 1.1 * m.quarter_mass * m.gravity * m.wheel_radius / m.wheel_inertia
    d2_ref = m.inlet_gain * math.sqrt(m.supply_pressure - 4.0e6)
    dist = data.get("disturbances", {})
    d1 = sum(abs(s["amplitude"]) for s in dist.get("d1", []))
    d2 = sum(abs(s["amplitude"]) for s in dist.get("d2", []))
    return {"d1_fraction": d1 / d1_ref, "d2_fraction": d2 / d2_ref}


def _name(row: Mapping[str, Any]) -> str:
    from ecu.registry import information_label

    return f"{row['controller']}:{row['gains']}" + information_label(row["information"])


def breakdown(rows: Sequence[Mapping[str, Any]], conditions: Mapping[str, Mapping[str, float]],
              reference: str) -> list[dict[str, Any]]:
    """One object per (cell name, slip_target, sensors): statistics, paired differences to the
    reference and the paired stop_ratio difference per condition bin."""
    ok = [dict(r, **conditions.get(r["scenario_file"], {})) for r in rows if r.get("status") == "ok"]
    cells: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in ok:
        cells.setdefault((_name(r), r["slip_target"], r["sensors"]), []).append(r)
    out = []
    for (name, mode, sensors), mine in cells.items():
        ref = {r["scenario_file"]: r for r in cells.get((reference, mode, sensors), [])}
        item: dict[str, Any] = {"cell": name, "slip_target": mode, "sensors": sensors, "n": len(mine)}
        for metric in ("stop_ratio", "slip_mae", "longest_lock_s"):
            item[metric] = describe(mine, metric)
        for metric in ("stop_ratio", "slip_mae"):
            these = {r["scenario_file"]: r[metric] for r in mine if _finite(r.get(metric))}
            base = {f: r[metric] for f, r in ref.items() if _finite(r.get(metric))}
            item[f"paired_{metric}"] = paired_difference(these, base) if base else None
        by: dict[str, list[dict[str, Any]]] = {}
        for condition, bins in CONDITIONS.items():
            key = _KEY[condition]
            entries = []
            for label, low, high in bins:
                these = {r["scenario_file"]: r["stop_ratio"] for r in mine
                         if _finite(r.get("stop_ratio")) and low <= float(r.get(key, math.nan)) < high}
                base = {f: r["stop_ratio"] for f, r in ref.items() if _finite(r.get("stop_ratio"))}
                entries.append({"bin": label, **(paired_difference(these, base) if these and base else {"n": 0})})
            by[condition] = entries
        item["by_condition"] = by
        out.append(item)
    return out


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _f(value: Any, digits: int = 4) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _ci(paired: Mapping[str, Any] | None, digits: int = 4) -> str:
    if not paired or paired.get("mean_difference") is None:
        return "—"
    return (f"{paired['mean_difference']:+.{digits}f} ({paired['ci95_low']:+.{digits}f}, "
            f"{paired['ci95_high']:+.{digits}f})")


def markdown(items: Sequence[Mapping[str, Any]], reference: str) -> str:
    lines = [f"| cell | slip target | n | stop/ideal mean | p95 | worst | slip MAE mean | p95 | worst "
             f"| longest lock mean, s | worst, s | Δ stop/ideal vs {reference} (95 % CI) | Δ slip MAE (95 % CI) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for it in items:
        r, s, k = it["stop_ratio"], it["slip_mae"], it["longest_lock_s"]
        lines.append(f"| {it['cell']} | {it['slip_target']} | {it['n']} | {_f(r['mean'])} | {_f(r['p95'])} "
                     f"| {_f(r['worst'])} | {_f(s['mean'])} | {_f(s['p95'])} | {_f(s['worst'])} "
                     f"| {_f(k['mean'], 3)} | {_f(k['worst'], 3)} | {_ci(it['paired_stop_ratio'])} "
                     f"| {_ci(it['paired_slip_mae'])} |")
    lines += ["", f"Paired Δ stop/ideal vs {reference} by condition (mean, 95 % CI, n):", ""]
    conditions = list(CONDITIONS)
    for it in items:
        if it["cell"] == reference:
            continue
        lines.append(f"- **{it['cell']}, {it['slip_target']}**: " + "; ".join(
            f"{c}: " + ", ".join(f"{e['bin']} {_ci(e, 3)} n={e['n']}" for e in it["by_condition"][c])
            for c in conditions))
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m abs_hil.sweep.breakdown", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", help="a sweep's --out folder")
    parser.add_argument("--reference", default="ndo:family", help="the reference cell (default ndo:family)")
    parser.add_argument("--controllers", help="comma-separated cell names to keep (default all)")
    parser.add_argument("--count", type=int, help="only scenarios 0 … N − 1")
    parser.add_argument("--markdown", metavar="FILE", help="also write the tables here")
    args = parser.parse_args(argv)
    folder = Path(args.folder)
    rows = rowfile.latest(rowfile.read_journal(folder / rowfile.JOURNAL))
    if args.count is not None:
        rows = [r for r in rows if r.get("index") is not None and int(r["index"]) < args.count]
    keep = None if not args.controllers else set(args.controllers.split(","))
    if keep:
        rows = [r for r in rows if _name(r) in keep or _name(r) == args.reference]
    files = {r["scenario_file"] for r in rows}
    conditions = {f: scenario_conditions(folder / rowfile.SCENARIO_FOLDER / f) for f in files}
    items = breakdown(rows, conditions, args.reference)
    order = {name: i for i, name in enumerate(args.controllers.split(","))} if args.controllers else {}
    items.sort(key=lambda it: (it["slip_target"], order.get(it["cell"], len(order)), it["cell"]))
    text = markdown(items, args.reference)
    print(text)
    if args.markdown:
        Path(args.markdown).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
