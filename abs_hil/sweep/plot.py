"""The sweep's figure: stop distance / ideal per cell (violins, with the median and the
p5–p95 span marked), and the worst cases listed by scenario file beside it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..plot import _pyplot
from .summary import CELL_COLUMNS, worst_cases


def _label(cell: Mapping[str, Any], varying: Sequence[str]) -> str:
    """The cell's controller and the columns that vary among the cells; an oracle cell's
    controller is labelled `` (oracle)`` as in every table."""
    from ecu.registry import information_label

    names = [f"{cell['controller']}{information_label(str(cell['information']))}"]
    return "\n".join([*names, *(str(cell[k]) for k in varying if k != "information")])


def plot_sweep(rows: Sequence[Mapping[str, Any]], summary: Sequence[Mapping[str, Any]], path: str | Path, *,
               title: str = "", worst: int = 12) -> Path:
    """Write the figure to ``path`` (PNG, PDF or SVG by its extension)."""
    plt = _pyplot()
    varying = [k for k in CELL_COLUMNS[1:] if len({c[k] for c in summary}) > 1]
    fig, (ax, side) = plt.subplots(1, 2, figsize=(14, 6.5), gridspec_kw={"width_ratios": [2.6, 1.0]})
    data: list[np.ndarray] = []
    labels = []
    for cell in summary:
        ratios = [float(r["stop_ratio"]) for r in rows if r.get("status") == "ok"
                  and all(r[k] == cell[k] for k in CELL_COLUMNS) and r.get("stop_ratio") is not None]
        data.append(np.array(ratios) if ratios else np.array([np.nan]))
        labels.append(_label(cell, varying) + f"\nn={len(ratios)}")
    positions = np.arange(1, len(data) + 1)
    drawable = [i for i, d in enumerate(data) if np.isfinite(d).sum() >= 2]
    if drawable:
        parts = ax.violinplot([data[i] for i in drawable], positions=positions[drawable], showmedians=True,
                              showextrema=True, quantiles=[[0.05, 0.95]] * len(drawable))
        for body in parts["bodies"]:
            body.set_alpha(0.45)
    for i, values in enumerate(data):
        finite = values[np.isfinite(values)]
        ax.scatter(np.full(finite.size, positions[i]) + np.linspace(-0.08, 0.08, finite.size), finite, s=4,
                   color="black", alpha=0.35, zorder=3)
    ax.axhline(1.0, color="grey", lw=0.8, ls="--")
    ax.set_xticks(positions, labels, fontsize=8)
    ax.set_ylabel("stop distance / friction-peak ideal")
    ax.set_title(title or "stop distance / ideal per cell (violin: p5, median, p95, extremes)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)

    side.axis("off")
    lines = [f"worst {worst} stops (stop distance / ideal)", ""]
    for r in worst_cases(rows, worst):
        ratio = "no stop" if r.get("stop_ratio") is None else f"{float(r['stop_ratio']):.3f}"
        lines.append(f"{ratio:>8}  {r['scenario_file']}  {r['controller']}/{r['slip_target']}")
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        lines += ["", f"{len(failed)} failed cells (see the rows' error)"]
    side.text(0.0, 1.0, "\n".join(lines), va="top", ha="left", family="monospace", fontsize=7.5,
              transform=side.transAxes)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
