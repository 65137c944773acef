"""The output of ``abs-hil timing``: the printed table and the log-scale histograms."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .stats import STATS_KEYS, log_bins

REPORTED = ("wakeup_lateness_us", "compute_us", "read_us", "update_us", "write_us", "period_us",
            "sensor_to_actuator_us", "sensor_age_us", "bus_to_ecu_us", "round_trip_us")


def print_report(title: str, report: dict[str, Any]) -> None:
    """One run's report (``analysis.analyse``) as a table, µs."""
    print(title)
    dropped = report.get("dropped_steps") or 0
    print(f"  ticks {report['ticks']} (expected ≈ {report['expected_ticks']}), missed deadlines "
          f"{report['missed_deadlines']}, overruns {report['overruns']}, ticks with a fresh sensor frame "
          f"{report['fresh_sensor_ratio'] * 100:.1f} %; the peer missed {report['peer_missed_deadlines']}"
          + (f"; {dropped} steps beyond the record's capacity not recorded" if dropped else ""))
    print(f"  {'µs':<32}" + "".join(f"{k:>10}" for k in STATS_KEYS) + f"{'n':>9}")
    for key in (*REPORTED, "sensor_to_actuator_ecu_only_us"):
        s = report.get(key)
        if not s or not s.get("n"):
            continue
        print(f"  {key[:-3]:<32}" + "".join(f"{s[k]:>10.1f}" for k in STATS_KEYS) + f"{s['n']:>9}")
    if report.get("phase"):
        print(f"  phase: {report['phase']}")
    print(f"  start-up: imports done {report['startup_imports_s']:.3f} s, ready {report['startup_ready_s']:.3f} s, "
          f"first valve frame {report['startup_to_first_valve_s']:.3f} s after spawn; ECU peak RSS "
          f"{report['ecu_peak_rss_mb']:.1f} MB (numpy imported by then: {report.get('ecu_imported_numpy')})")
    print("  applied: " + ("; ".join(report["settings_applied"]) or "none"))
    print("  refused: " + ("; ".join(report["settings_refused"]) or "none"))


def plot_histograms(report: dict[str, Any], path: str | Path, title: str) -> None:
    """Log-scale histograms (log x and log counts) of every measure, one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    samples = report["_samples"]
    keys = [k for k in ("wakeup_lateness_us", "compute_us", "period_us", "sensor_to_actuator_us",
                        "sensor_age_us", "round_trip_us") if k in samples and report[k]["n"]]
    fig, axes = plt.subplots(len(keys), 1, figsize=(8, 2.2 * len(keys)), squeeze=False)
    for ax, key in zip(axes[:, 0], keys, strict=True):
        x = np.asarray(samples[key], dtype=float)
        x = x[np.isfinite(x)]
        neg = int((x <= 0).sum())
        ax.hist(x[x > 0], bins=log_bins(x), color="tab:blue")
        ax.set_xscale("log")
        ax.set_yscale("log")
        s = report[key]
        ax.set_title(f"{key}: p50 {s['p50']:.1f}, p99 {s['p99']:.1f}, p99.9 {s['p999']:.1f}, max {s['max']:.1f}"
                     + (f" ({neg} ≤ 0 not shown)" if neg else ""), fontsize=9)
        ax.set_xlabel("µs")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

