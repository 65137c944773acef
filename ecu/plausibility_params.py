"""The sensor plausibility checks' parameters (``PlausibilityParams``).

A module apart from ``ecu.plausibility`` (the checks), as ``ecu.ndo_params`` is apart from
``ecu.ndo``: mypyc cannot build a dataclass on the interpreted base
``abs_common.params.Params`` (docs/speed.md). What each check does and why each value is
what it is: ``ecu.plausibility`` and docs/plausibility.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from abs_common.errors import ConfigError
from abs_common.params import NOMINAL, ModelParams, Params, require_int, require_range


@dataclass(frozen=True, slots=True)
class PlausibilityParams(Params):
    """The plausibility checks' bounds and confirmation counts (counts in fresh sensor
    samples, one per control cycle; the wheel-speed checks of the production preset count
    tone-wheel edges where they say so).

    friction_max: the largest tyre-road friction coefficient any road gives (μ_max, –).
    disturbance_bound: the largest unmodelled wheel acceleration (d̄, rad/s²; the paper
    bounds the disturbance at 5–10 % of the braking torque the tyre can take: 10 % of
    μ_max·F_z·Φ/J on the nominal wheel is 235 rad/s²). model_margin: the relative
    uncertainty of the nominal J, k_p, C_f and F_z the bounds use (the evaluation family
    draws ±10 %). pressure_disturbance: the largest unmodelled chamber-pressure rate
    as a fraction of the inlet's flow gain at 4 MPa (Remark 1: 10–15 %).

    jump_rate: rad/s², how far the wheel's acceleration may depart from the one the
    friction estimate and the measured pressure predict (the innovation's bound, per
    second of elapsed time). speed_allowance: rad/s, the measurement's own error on one
    sample (the bus's 0.01 rad/s, the edges' timer and learned-tooth residue);
    relative_allowance: the part of it proportional to ω (–). jump_cycles: samples in a
    row outside the innovation's envelope that confirm a jump.

    noise_threshold: the anti-correlation of successive innovations, each scaled by its
    bound (–), above which the wheel speed is noisy; edge_noise_threshold: the same for
    the production preset's edge periods, which carry the tone wheel's own pitch errors
    (exposed at twice their size when a lost count misaligns the learned tooth table);
    noise_weight: the exponential average's
    weight of the newest sample (–); noise_cycles: samples in a row above the threshold
    that confirm noise.

    frozen_cycles: samples in a row of an unchanged wheel speed that confirm it stuck, if
    the vehicle's speed changed meanwhile by more than frozen_min_change (rad/s, over the
    wheel radius) and the vehicle is faster than frozen_min_speed (m/s: a wheel that holds
    its speed while the car crawls to a stop is common). min_wheel_speed: rad/s, below it
    the wheel may stand (no stuck verdict).
    edge_margin: the relative slack on the latest time the next tone-wheel edge must come;
    edge_cycles: cycles in a row with the edge overdue that confirm the edges stuck.

    friction_margin: the slack (–) on the friction estimate's range [0, μ_max] beyond the
    model and disturbance terms; friction_cycles: samples in a row outside it that confirm
    the pressure implausible. pressure_frozen_cycles: samples in a row of an unchanged
    pressure that confirm it stuck, if the valves' flow meanwhile says it moved by more than
    pressure_min_change (Pa) and the pressure is above pressure_min (Pa: below it the driver
    may not brake, and no flow reaches the chamber whatever the valves) and below
    pressure_ceiling·p0 (near the supply pressure sits a plant whose valves were
    de-energised, which ignores the ECU's commands until it takes them again).
    accel_frozen_cycles: samples in a row of an unchanged accelerometer reading that
    confirm it stuck (a live sensor's noise exceeds its step).

    model: the nominal wheel and hydraulics (J, Φ, m, g, k_p, g2, g3, p0).
    """

    _key_prefix: ClassVar[str] = "plausibility"

    friction_max: float = 1.2
    disturbance_bound: float = 235.0
    model_margin: float = 0.15
    pressure_disturbance: float = 0.15
    jump_rate: float = 3000.0
    speed_allowance: float = 0.5
    relative_allowance: float = 0.01
    jump_cycles: int = 2
    noise_threshold: float = 0.01
    edge_noise_threshold: float = 0.03
    noise_weight: float = 0.125
    noise_cycles: int = 5
    frozen_cycles: int = 45
    frozen_min_change: float = 0.05
    frozen_min_speed: float = 5.0
    min_wheel_speed: float = 2.0
    edge_margin: float = 0.25
    edge_cycles: int = 3
    friction_margin: float = 0.1
    friction_cycles: int = 20
    pressure_frozen_cycles: int = 20
    pressure_min_change: float = 50e3
    pressure_min: float = 0.2e6
    pressure_ceiling: float = 0.9
    accel_frozen_cycles: int = 10
    model: ModelParams = NOMINAL

    def __post_init__(self) -> None:
        p = "plausibility."
        require_range(p + "friction_max", self.friction_max, 0.1, 3.0)
        require_range(p + "disturbance_bound", self.disturbance_bound, 0.0, 1e4)
        require_range(p + "model_margin", self.model_margin, 0.0, 0.9)
        require_range(p + "pressure_disturbance", self.pressure_disturbance, 0.0, 1.0)
        require_range(p + "jump_rate", self.jump_rate, 0.0, 1e5, low_open=True)
        require_range(p + "speed_allowance", self.speed_allowance, 0.0, 100.0)
        require_range(p + "relative_allowance", self.relative_allowance, 0.0, 1.0)
        require_int(p + "jump_cycles", self.jump_cycles, 1, 1000)
        require_range(p + "noise_threshold", self.noise_threshold, 0.0, 1.0, low_open=True)
        require_range(p + "edge_noise_threshold", self.edge_noise_threshold, 0.0, 1.0, low_open=True)
        require_range(p + "noise_weight", self.noise_weight, 0.0, 1.0, low_open=True)
        require_int(p + "noise_cycles", self.noise_cycles, 1, 1000)
        require_int(p + "frozen_cycles", self.frozen_cycles, 2, 10_000)
        require_range(p + "frozen_min_change", self.frozen_min_change, 0.0, 100.0)
        require_range(p + "frozen_min_speed", self.frozen_min_speed, 0.0, 100.0)
        require_range(p + "min_wheel_speed", self.min_wheel_speed, 0.0, 100.0)
        require_range(p + "edge_margin", self.edge_margin, 0.0, 10.0)
        require_int(p + "edge_cycles", self.edge_cycles, 1, 1000)
        require_range(p + "friction_margin", self.friction_margin, 0.0, 10.0)
        require_int(p + "friction_cycles", self.friction_cycles, 1, 10_000)
        require_int(p + "pressure_frozen_cycles", self.pressure_frozen_cycles, 2, 10_000)
        require_range(p + "pressure_min_change", self.pressure_min_change, 0.0, 1e8)
        require_range(p + "pressure_min", self.pressure_min, 0.0, 1e8)
        require_range(p + "pressure_ceiling", self.pressure_ceiling, 0.0, 1.0)
        require_int(p + "accel_frozen_cycles", self.accel_frozen_cycles, 2, 10_000)
        if not isinstance(self.model, ModelParams):
            raise ConfigError(p + "model", "a ModelParams", self.model)


DEFAULT_PLAUSIBILITY = PlausibilityParams()
"""The shipped bounds and counts."""
