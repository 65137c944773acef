"""Plots of a run: the panels of the paper's Figures 4–8 in one PNG.

matplotlib is imported here only, never on the ECU's or the plant's import path.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(columns: Mapping[str, np.ndarray], path: str | Path, *, title: str = "",
             theta: np.ndarray | None = None, surface_changes: tuple[float, ...] = ()) -> Path:
    """Write one PNG with six panels: wheel speed vs ω_opt (Fig. 4), slip vs λ_opt
    (Fig. 5), D̂1 and D̂2 (Fig. 6), θ̂ (Fig. 7), valve duties and pressures (Fig. 8).

    ``columns`` holds arrays named as abs_hil.sim.TRACE_COLUMNS (missing ones are skipped).
    With the production sensors the wheel-speed panel also shows the ECU's estimates
    (``ecu_wheel_speed``, ``ecu_vehicle_speed``/Φ), and a fourth row v̂ against v (with the
    relative error) and the ECU's ω̂ against the true ω (their difference); after a lead-in
    the brake onset is the dashed line at t = 0.
    """
    from abs_common.params import NOMINAL

    radius = NOMINAL.wheel_radius
    plt = _pyplot()
    t = np.asarray(columns["time"])

    def has(name: str) -> bool:
        return name in columns and np.isfinite(np.asarray(columns[name], dtype=float)).any()

    estimated = has("ecu_wheel_speed") and not np.array_equal(np.asarray(columns["ecu_wheel_speed"]),
                                                               np.asarray(columns["wheel_speed"]))
    fig, axes = plt.subplots(4 if estimated else 3, 2, figsize=(13, 13 if estimated else 10), sharex=True)
    ax = axes.ravel()

    ax[0].plot(t, columns["wheel_speed"], label="wheel speed ω")
    if has("wheel_speed_target"):
        ax[0].plot(t, columns["wheel_speed_target"], "--", label="target ω_opt")
    if has("vehicle_speed"):
        ax[0].plot(t, np.asarray(columns["vehicle_speed"]) / radius, ":", label="v/Φ (free rolling)")
    if estimated:
        ax[0].plot(t, columns["ecu_wheel_speed"], lw=0.6, alpha=0.7, label="ECU's ω̂ (edges)")
        if has("ecu_vehicle_speed"):
            ax[0].plot(t, np.asarray(columns["ecu_vehicle_speed"]) / radius, "-.", lw=0.8, label="ECU's v̂/Φ")
    ax[0].set_ylabel("rad/s")
    ax[0].set_title("Wheel speed (Fig. 4)")

    ax[1].plot(t, columns["slip"], label="slip λ")
    ax[1].plot(t, columns["slip_target"], "--", label="target λ_opt")
    ax[1].set_ylabel("slip")
    ax[1].set_ylim(-0.02, max(0.5, float(np.nanmax(columns["slip"])) * 1.05) if len(t) else 1.0)
    ax[1].set_title("Slip (Fig. 5)")

    if has("d1_estimate"):
        ax[2].plot(t, columns["d1_estimate"], label="D̂1 (rad/s²)")
        ax[2].set_ylabel("D̂1, rad/s²")
        if has("d2_estimate"):
            twin = ax[2].twinx()
            twin.plot(t, np.asarray(columns["d2_estimate"]) / 1e6, color="tab:red", alpha=0.7, label="D̂2 (MPa/s)")
            twin.set_ylabel("D̂2, MPa/s", color="tab:red")
    ax[2].set_title("Disturbance estimates (Fig. 6)")

    if theta is not None and theta.size:
        for i in range(theta.shape[1]):
            ax[3].plot(t, theta[:, i], label=f"θ̂{i + 1}")
    elif has("theta_norm"):
        ax[3].plot(t, columns["theta_norm"], label="‖θ̂‖")
    ax[3].set_title("RBF weights θ̂ (Fig. 7)")

    ax[4].plot(t, columns["inlet_valve_duty"], label="inlet duty D_v1", lw=0.8)
    ax[4].plot(t, columns["outlet_valve_duty"], label="outlet duty D_v2", lw=0.8)
    ax[4].set_ylim(-0.05, 1.05)
    ax[4].set_title("Valve duties (Fig. 8)")
    ax[4].set_xlabel("time, s")

    ax[5].plot(t, np.asarray(columns["chamber_pressure"]) / 1e6, label="chamber x2")
    if has("wheel_cylinder_pressure"):
        ax[5].plot(t, np.asarray(columns["wheel_cylinder_pressure"]) / 1e6, label="wheel cylinder x2(t−T)")
    if has("pressure_command"):
        ax[5].plot(t, np.asarray(columns["pressure_command"]) / 1e6, "--", label="command ᾱ1", lw=0.8)
    ax[5].set_ylabel("MPa")
    ax[5].set_title("Pressure")
    ax[5].set_xlabel("time, s")

    if estimated:
        v = np.asarray(columns["vehicle_speed"], dtype=float)
        ax[6].plot(t, v, label="vehicle speed v")
        if has("ecu_vehicle_speed"):
            v_hat = np.asarray(columns["ecu_vehicle_speed"], dtype=float)
            ax[6].plot(t, v_hat, "--", label="ECU's v̂")
            with np.errstate(invalid="ignore", divide="ignore"):
                rel = np.where((v > 5.0) & (t >= 0.0), (v_hat - v) / v, np.nan) * 100.0
            twin = ax[6].twinx()
            twin.plot(t, rel, color="tab:red", lw=0.6, alpha=0.7)
            twin.set_ylabel("(v̂ − v)/v, % (from the onset, v > 5 m/s)", color="tab:red")
        ax[6].set_ylabel("m/s")
        ax[6].set_title("Vehicle speed: v̂ against v")
        ax[6].set_xlabel("time, s")
        started = t >= t[0] + 0.02 if len(t) else t >= 0.0     # the first two edges
        ax[7].plot(t[started], (np.asarray(columns["ecu_wheel_speed"]) - np.asarray(columns["wheel_speed"]))[started],
                   lw=0.6, label="ω̂ − ω")
        ax[7].set_ylabel("rad/s")
        ax[7].set_title("Wheel speed: the ECU's ω̂ (edges) against the true ω")
        ax[7].set_xlabel("time, s")
        ax[4].set_xlabel("")
        ax[5].set_xlabel("")

    lead_in = len(t) > 0 and float(t[0]) < 0.0
    for a in ax:
        for change in surface_changes:
            a.axvline(change, color="grey", lw=0.6, ls=":")
        if lead_in:
            a.axvline(0.0, color="black", lw=0.6, ls="--")
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="best", fontsize=8)
        a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
