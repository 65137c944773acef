"""The NDO controller's parameters (``NdoParams``) and its gain presets.

A module apart from ``ecu.ndo``, which re-exports every name: ``ecu.ndo`` is compiled
with mypyc (setup.py), and mypyc cannot build a dataclass on the interpreted base
``abs_common.params.Params`` (docs/speed.md). The equations and the symbols are in
``ecu.ndo``'s docstring.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from abs_common.errors import ConfigError
from abs_common.params import NOMINAL, PAPER_DELAY, DelaySchedule, ModelParams, Params, require_range

X3_ESTIMATES = ("model", "ndo")


@dataclass(frozen=True, slots=True)
class NdoParams(Params):
    """Every gain and parameter of the NDO controller (Section 4 of the paper).

    k1, k2: surface gains (1/s). gamma1, gamma2 (γ1, γ2): disturbance weights.
    varsigma1, varsigma2 (ς1, ς2): NDO gains. eta (η), c: adaptive law rate and
    leakage. n1 (rad/s²), n2 (rad/s): delay compensator; n1/n2 (s⁻¹) is the rate at
    which its correction w = n2·tanh ζ leaks, n2 bounds |w|. tau (τ, s): command
    filter. rbf_nodes (M), rbf_width: the Gaussian network on ψ = λ with centres
    evenly spaced on [−1, 1]. model: the nominal plant the controller knows.
    delay: the known T(t). x3_estimate: "model" (a model copy driven by measured x2)
    or "ndo" (f2(x3) = 0, left to NDO 2). min_speed (m/s) and min_pressure (Pa):
    guards. low_speed (m/s, 0 = off) and low_speed_margin (–): the low-speed slip
    margin. max_wheel_speed (rad/s) and max_speed (m/s): input clipping.
    delay_compensator: False holds s = tanh ζ at 0 (an ablation, docs/ablation.md: the
    step's s update then multiplies by 1 and adds 0, so z1 = x1 − ω_opt and α1 has no n1·s).
    """

    k1: float = 110.0
    k2: float = 80.0
    gamma1: float = 3.0
    gamma2: float = 1.0
    varsigma1: float = 2.0
    varsigma2: float = 5.0
    eta: float = 600.0
    c: float = 0.001
    n1: float = 70.0
    n2: float = 70.0
    tau: float = 1e-4
    rbf_nodes: int = 5
    rbf_width: float = 0.707
    x3_estimate: str = "model"
    min_speed: float = 0.5
    min_pressure: float = 1e3
    low_speed: float = 0.0
    low_speed_margin: float = 0.0
    max_wheel_speed: float = 1000.0
    max_speed: float = 100.0
    delay_compensator: bool = True
    model: ModelParams = NOMINAL
    delay: DelaySchedule = PAPER_DELAY

    def __post_init__(self) -> None:
        for key, (low, high) in _RANGES.items():
            require_range(key, getattr(self, key), low, high, low_open=key not in _CLOSED)
        if isinstance(self.rbf_nodes, bool) or not isinstance(self.rbf_nodes, int) or not 1 <= self.rbf_nodes <= 64:
            raise ConfigError("rbf_nodes", "an integer in [1, 64]", self.rbf_nodes)
        if not isinstance(self.delay_compensator, bool):
            raise ConfigError("delay_compensator", "true or false", self.delay_compensator)
        if self.x3_estimate not in X3_ESTIMATES:
            raise ConfigError("x3_estimate", f"one of {', '.join(X3_ESTIMATES)}", self.x3_estimate)
        if not isinstance(self.model, ModelParams):
            raise ConfigError("model", "a ModelParams", self.model)
        if not isinstance(self.delay, DelaySchedule):
            raise ConfigError("delay", "a DelaySchedule", self.delay)


_RANGES: dict[str, tuple[float, float]] = {
    "k1": (0.0, 1e4), "k2": (0.0, 1e5), "gamma1": (0.0, 100.0), "gamma2": (0.0, 100.0),
    "varsigma1": (0.0, 1e4), "varsigma2": (0.0, 1e4), "eta": (0.0, 1e6), "c": (0.0, 100.0),
    "n1": (0.0, 1e6), "n2": (0.0, 1e6), "tau": (0.0, 1.0), "rbf_width": (0.0, 10.0),
    "min_speed": (0.0, 10.0), "min_pressure": (0.0, 1e6),
    "low_speed": (0.0, 50.0), "low_speed_margin": (0.0, 0.9),
    "max_wheel_speed": (0.0, 1e4), "max_speed": (0.0, 1e3),
}
_CLOSED = {"gamma1", "gamma2", "varsigma1", "varsigma2", "eta", "c", "low_speed", "low_speed_margin"}

# The gains printed in Section 4 of the paper (no low-speed margin).
PAPER_GAINS = NdoParams()

# The default (docs/controller-tuning.md): the printed gains except a pressure loop and
# NDO 2 fast enough for the 1.5–9 Hz d2 (k2, ς2), NDO 1 at ς1·γ1 = 24 s⁻¹, the delay
# compensator's leak n1/n2 = 40 s⁻¹, f2(x3) left to NDO 2, and the low-speed slip margin.
TUNED_GAINS = replace(PAPER_GAINS, k2=300.0, varsigma1=8.0, varsigma2=100.0, n1=2800.0,
                      x3_estimate="ndo", low_speed=5.0, low_speed_margin=0.2)

# The one tuning protocol on the tuning family (docs/tuning-protocol.md): `abs-hil tune ndo
# --budget 2000 --scenarios 20` from `tuned`: 50 candidates, J 1.0813 (tuned) → 1.0592 (best,
# candidate 49), values to 4 significant digits; k1 ended at its range's upper edge (600 s⁻¹).
FAMILY_GAINS = replace(TUNED_GAINS, k1=600.0, k2=383.5, varsigma1=13.96, varsigma2=51.37, n1=3235.0)

ABLATIONS: dict[str, dict[str, Any]] = {
    "no-rbf": {"eta": 0.0},
    "no-ndo1": {"gamma1": 0.0, "varsigma1": 0.0},
    "no-ndo2": {"gamma2": 0.0, "varsigma2": 0.0},
    "no-delay-comp": {"delay_compensator": False},
}
"""What each ablation of docs/ablation.md sets (on top of the ``family`` gains):

- ``no-rbf``: η = 0, so θ̂ stays at its start (0) and θ̂ᵀR(ψ) = 0 at every step.
- ``no-ndo1``: ς1 = 0, so r̂1' = 0, r̂1 = 0 and D̂1 = r̂1 + ς1·z1 = 0; γ1 = 0 as well (γ1·D̂1 = 0).
- ``no-ndo2``: ς2 = 0 and γ2 = 0 likewise: D̂2 = 0.
- ``no-delay-comp``: ``delay_compensator = False``: s = tanh ζ stays 0, so w = n2·s = 0 in z1
  and n1·s = 0 in α1 and r̂1'."""

PRESETS: dict[str, NdoParams] = {
    "tuned": TUNED_GAINS, "paper": PAPER_GAINS, "family": FAMILY_GAINS,
    **{f"family-{name}": FAMILY_GAINS.with_values(values) for name, values in ABLATIONS.items()},
}
"""``tuned`` (the default, the paper scenario's tuning), ``paper`` (the printed gains),
``family`` (the tuning protocol's) and the ablations of ``family``."""
