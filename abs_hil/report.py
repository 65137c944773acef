"""Printing and writing results: the short table, JSON."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from abs_common.process import write_json

__all__ = ["format_value", "print_table", "METRIC_UNITS", "write_json"]   # write_json: re-exported for the commands


def format_value(value: Any, digits: int = 4) -> str:
    """A value for a table: — for none/NaN/inf, yes/no, floats to ``digits`` significant digits."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 10 ** digits else f"{value:.0f}"
    return str(value)


def print_table(title: str, rows: Mapping[str, Any], *, units: Mapping[str, str] | None = None) -> None:
    units = units or {}
    width = max((len(k) for k in rows), default=10)
    print(title)
    for key, value in rows.items():
        unit = units.get(key, "")
        print(f"  {key:<{width}}  {format_value(value)}{(' ' + unit) if unit else ''}")


METRIC_UNITS = {
    "slip_mae": "", "slip_mae_settled": "", "max_slip": "", "stop_time_s": "s", "stop_distance_m": "m",
    "wheel_lock_s": "s", "longest_lock_s": "s", "wall_time_s": "s", "realtime_factor": "× real time",
}
