"""The ECU's one configuration path: command-line flags or a mapping → ``EcuConfig``
→ the controller, the pure core and the node.

``python -m ecu``, the rig's in-process path, ``abs-hil timing``, the fault
campaign and the offline runner behind ``sim`` and ``compare`` all build their ECU
through ``ecu_config`` and ``build_core``, so what the ECU process does and what
an offline run does cannot drift apart.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, fields
from typing import Any
from collections.abc import Mapping

from abs_common.errors import ConfigError
from abs_common.frames import SENSOR_PRESETS
from abs_common.params import PAPER_DELAY, DelaySchedule, require_int, require_range
from abs_common.profile import CLASSIC, ProfileSettings, add_profile_arguments, profile_settings

from .base import Controller
from .core import EcuCore
from .estimation.delay import DELAY_MODELS, NOMINAL_DELAY, default_delay_model, known_delay
from .estimation.pipeline import ProductionPipeline
from .plausibility import PlausibilityMonitor
from .plausibility_params import DEFAULT_PLAUSIBILITY, PlausibilityParams

TRIGGERS = ("frame", "timer")
CLOCKS = ("lockstep", "realtime")


@dataclass(frozen=True, slots=True)
class EcuConfig:
    """Everything the ECU process is told.

    dt: control step, s. clock: ``lockstep`` (the plant waits for each command, so
    wall-clock timeouts do not apply and the frame trigger is implied) or
    ``realtime``. trigger: ``frame`` (a step on each fresh sensor frame) or
    ``timer`` (time-triggered at dt on the ECU's own clock). stop_speed: below this
    reference speed (m/s) the ABS hands back to base braking. default_slip_target:
    used until the bench's first SlipTarget frame. delay: the T(t) the ECU is told.
    peer_timeout: s without a sensor frame before a missing plant is reported (again
    every peer_timeout). recovery_frames: fresh frames in a row that leave FAILSAFE.
    busy_wait: the timer trigger's spin before each deadline, s. failsafe_after: s
    of stale sensor data before FAILSAFE (before that: a pressure hold). controller,
    gains, slip_target: what ``ecu.registry.make_controller`` builds (``hint``: the
    bench's slip target; ``estimate``: the ECU's own). max_steps: stop after this
    many control steps (None: run until stopped). profile: the bus profile and its
    keys (``abs_common.profile``; classic by default). sensors: the plant's sensor preset,
    i.e. which sensor frame the ECU reads (``ideal``: PlantSensors; ``production``:
    ProductionSensors, through the measurement pipeline of ``ecu.estimation``). wheel_teeth:
    the tone wheel's teeth (production: a constant the ECU is built with). delay_model:
    ``exact`` (the controllers are told ``delay``, the scenario's T(t)) or ``nominal`` (a
    constant ``delay_nominal`` s, the ECU's calibration value; ``delay`` is ignored); None:
    the sensor preset's (``ecu.estimation.delay``: exact with ideal, nominal with production).
    ``known_delay`` is the T(t) the controllers and the estimators are told.
    plausibility: the sensor plausibility checks run (``ecu.plausibility``; a confirmed
    fault latches FAILSAFE until the ECU restarts); plausibility_params: their bounds and
    counts (a ``PlausibilityParams``, or in a mapping a table of its field names).
    """

    dt: float = 1e-3
    clock: str = "realtime"
    trigger: str = "frame"
    stop_speed: float = 1.0
    default_slip_target: float = 0.1
    delay: DelaySchedule = PAPER_DELAY
    peer_timeout: float = 2.0
    recovery_frames: int = 10
    busy_wait: float = 0.0
    failsafe_after: float = 0.02
    controller: str = "ndo"
    gains: str = "tuned"
    slip_target: str = "hint"
    max_steps: int | None = None
    profile: ProfileSettings = CLASSIC
    sensors: str = "ideal"
    wheel_teeth: int = 48
    delay_model: str | None = None
    delay_nominal: float = NOMINAL_DELAY
    plausibility: bool = True
    plausibility_params: PlausibilityParams = DEFAULT_PLAUSIBILITY

    def __post_init__(self) -> None:
        require_range("dt", self.dt, 1e-4, 0.02)
        if self.clock not in CLOCKS:
            raise ConfigError("clock", f"one of {', '.join(CLOCKS)}", self.clock)
        if self.trigger not in TRIGGERS:
            raise ConfigError("trigger", f"one of {', '.join(TRIGGERS)}", self.trigger)
        if self.clock == "lockstep" and self.trigger != "frame":
            raise ConfigError("trigger", "frame (lockstep steps on each sensor frame)", self.trigger)
        require_range("stop_speed", self.stop_speed, 0.0, 50.0)
        require_range("default_slip_target", self.default_slip_target, 0.0, 1.0, low_open=True)
        require_range("peer_timeout", self.peer_timeout, 0.0, 3600.0, low_open=True)
        require_range("busy_wait", self.busy_wait, 0.0, self.dt)
        require_range("failsafe_after", self.failsafe_after, 0.0, 10.0)
        require_int("recovery_frames", self.recovery_frames, 1, 10_000)
        if self.max_steps is not None:
            require_int("max_steps", self.max_steps, 1, 2**62)
        if not isinstance(self.delay, DelaySchedule):
            raise ConfigError("delay", "a DelaySchedule", self.delay)
        if not isinstance(self.profile, ProfileSettings):
            raise ConfigError("profile", "a ProfileSettings (abs_common.profile.profile_settings)", self.profile)
        if self.sensors not in SENSOR_PRESETS:
            raise ConfigError("sensors", f"one of {', '.join(SENSOR_PRESETS)}", self.sensors)
        require_int("wheel_teeth", self.wheel_teeth, 4, 100)
        if self.delay_model is not None and self.delay_model not in DELAY_MODELS:
            raise ConfigError("delay_model", f"one of {', '.join(DELAY_MODELS)}", self.delay_model)
        require_range("delay_nominal", self.delay_nominal, 0.0, 0.5)
        if not isinstance(self.plausibility, bool):
            raise ConfigError("plausibility", "true or false", self.plausibility)
        if not isinstance(self.plausibility_params, PlausibilityParams):
            raise ConfigError("plausibility_params", "a table of plausibility parameters", self.plausibility_params)

    @property
    def lockstep(self) -> bool:
        return self.clock == "lockstep"

    @property
    def effective_delay_model(self) -> str:
        """``delay_model``, or the sensor preset's when None."""
        return self.delay_model if self.delay_model is not None else default_delay_model(self.sensors)

    @property
    def known_delay(self) -> DelaySchedule:
        """The T(t) the controllers and the estimators are told (``ecu.estimation.delay``)."""
        return known_delay(self.effective_delay_model, self.delay, self.delay_nominal)


_FIELDS = {f.name for f in fields(EcuConfig)}


def add_ecu_arguments(parser: argparse.ArgumentParser) -> None:
    """The ECU's own flags (python-can's bus flags are added by the caller)."""
    parser.add_argument("--dt", type=float, default=1e-3, help="control step, s, in [0.0001, 0.02] (default 0.001)")
    parser.add_argument("--clock", choices=CLOCKS, default="realtime",
                        help="lockstep: step on each sensor frame, no wall-clock timeouts; "
                             "realtime (default): as on a bench")
    parser.add_argument("--trigger", choices=TRIGGERS, default="frame",
                        help="realtime: step on each sensor frame (default) or on a timer at dt")
    parser.add_argument("--busy-wait-us", type=float, default=0.0,
                        help="timer trigger: spin this long before each deadline, µs, in [0, dt]")
    parser.add_argument("--controller", default="ndo", help="controller: ndo (default), rule, smc, pi, lqr")
    parser.add_argument("--gains", default="tuned", help="NDO gain preset (tuned, paper)")
    parser.add_argument("--slip-target", choices=("hint", "estimate"), default="hint",
                        help="hint (default): the bench's SlipTarget frame, the paper's table; "
                             "estimate: the ECU's own online estimate from the wheel dynamics")
    parser.add_argument("--stop-speed", type=float, default=1.0, help="ABS ends below this speed, m/s, in [0, 50]")
    parser.add_argument("--default-slip-target", type=float, default=0.1,
                        help="slip target until the bench's first SlipTarget frame, in (0, 1]")
    parser.add_argument("--delay-mean", type=float, default=PAPER_DELAY.mean, help="known delay T: mean, s")
    parser.add_argument("--delay-amplitude", type=float, default=PAPER_DELAY.amplitude, help="T: amplitude, s")
    parser.add_argument("--delay-frequency", type=float, default=PAPER_DELAY.frequency, help="T: frequency, Hz")
    parser.add_argument("--peer-timeout", type=float, default=2.0,
                        help="report a missing plant after this many seconds without a sensor frame")
    parser.add_argument("--max-steps", type=int, default=None, help="stop after this many control steps")
    parser.add_argument("--sensors", choices=SENSOR_PRESETS, default="ideal",
                        help="the plant's sensor preset, the frame this ECU reads: ideal (default; PlantSensors) "
                             "or production (ProductionSensors: tone-wheel edges, pressure ADC, accelerometer)")
    parser.add_argument("--wheel-teeth", type=int, default=48, help="production: the tone wheel's teeth (default 48)")
    parser.add_argument("--no-plausibility", dest="plausibility", action="store_false",
                        help="switch the sensor plausibility checks off (ecu.plausibility; on by default)")
    add_delay_model_arguments(parser)
    add_profile_arguments(parser)


def add_delay_model_arguments(parser: argparse.ArgumentParser) -> None:
    """``--delay-model`` and ``--delay-nominal``: the delay the ECU knows (``ecu.estimation.delay``)."""
    parser.add_argument("--delay-model", choices=DELAY_MODELS, default=None,
                        help="exact: the scenario's T(t) (the --delay-* flags; the default with --sensors ideal); "
                             "nominal: the constant --delay-nominal, the ECU's calibration value (the default "
                             "with --sensors production)")
    parser.add_argument("--delay-nominal", type=float, default=NOMINAL_DELAY,
                        help=f"the nominal delay, s, in [0, 0.5] (default {NOMINAL_DELAY:g})")


def ecu_config(source: argparse.Namespace | Mapping[str, Any]) -> EcuConfig:
    """``EcuConfig`` from parsed flags (``add_ecu_arguments``) or from a mapping of its
    field names (``delay`` as a DelaySchedule or a {mean, amplitude, frequency} table).

    Raises:
        ConfigError: an unknown key or a value out of its range, named.
    """
    if isinstance(source, argparse.Namespace):
        ns = source
        values: dict[str, Any] = {
            "dt": ns.dt, "clock": ns.clock, "trigger": "frame" if ns.clock == "lockstep" else ns.trigger,
            "stop_speed": ns.stop_speed, "default_slip_target": ns.default_slip_target,
            "delay": {"mean": ns.delay_mean, "amplitude": ns.delay_amplitude, "frequency": ns.delay_frequency},
            "peer_timeout": ns.peer_timeout, "busy_wait": ns.busy_wait_us * 1e-6,
            "controller": ns.controller, "gains": ns.gains, "slip_target": ns.slip_target,
            "max_steps": ns.max_steps, "profile": profile_settings(ns),
            "sensors": getattr(ns, "sensors", "ideal"), "wheel_teeth": getattr(ns, "wheel_teeth", 48),
            "delay_model": getattr(ns, "delay_model", None),
            "delay_nominal": getattr(ns, "delay_nominal", NOMINAL_DELAY),
            "plausibility": getattr(ns, "plausibility", True),
        }
    else:
        values = dict(source)
        for key in values:
            if key not in _FIELDS:
                raise ConfigError(f"ecu.{key}", f"one of {', '.join(sorted(_FIELDS))}")
    if "profile" in values:
        values["profile"] = profile_settings(values["profile"])
    table = values.get("plausibility_params")
    if isinstance(table, Mapping):
        values["plausibility_params"] = PlausibilityParams().with_values(table)
    delay = values.get("delay")
    if isinstance(delay, Mapping):
        values["delay"] = DelaySchedule(**{k: delay[k] for k in ("mean", "amplitude", "frequency") if k in delay})
    return EcuConfig(**values)


def build_controller(config: EcuConfig) -> Controller:
    """The controller ``config`` names, told the delay ``config.known_delay``.

    Raises:
        ConfigError: unknown controller or gain preset.
    """
    from .registry import make_controller

    return make_controller(config.controller, gains=config.gains, delay=config.known_delay)


def build_core(config: EcuConfig, controller: Controller | None = None) -> EcuCore:
    """The pure ECU step of ``config`` (around ``controller`` if given, else the one it
    names), with the online slip-target estimator told the same delay and, for the
    production preset, the measurement pipeline (``ecu.estimation``) built with the
    configured tone wheel.

    Raises:
        ConfigError: unknown controller, gain preset or slip-target mode.
    """
    from dataclasses import replace

    from .slip_estimator import SlipTargetEstimator, SlipTargetEstimatorParams

    estimator = SlipTargetEstimator(replace(SlipTargetEstimatorParams(), delay=config.known_delay))
    return EcuCore(controller if controller is not None else build_controller(config), estimator,
                   stop_speed=config.stop_speed, default_slip_target=config.default_slip_target,
                   slip_target=config.slip_target, pipeline=build_pipeline(config),
                   plausibility=build_plausibility(config))


def build_plausibility(config: EcuConfig) -> PlausibilityMonitor | None:
    """The sensor plausibility checks of ``config`` (the production preset's edge check with
    its tone wheel's pitch); None when switched off."""
    if not config.plausibility:
        return None
    from .estimation.edges import EdgeSpeedParams

    pitch = EdgeSpeedParams(tooth_count=config.wheel_teeth).pitch if config.sensors == "production" else 0.0
    return PlausibilityMonitor(config.plausibility_params, pitch)


def build_pipeline(config: EcuConfig) -> ProductionPipeline | None:
    """The production preset's measurement pipeline, built with ``config``'s tone wheel; None
    for the ideal preset (its readings go to the controller as they are)."""
    if config.sensors != "production":
        return None
    from .estimation.edges import EdgeSpeedParams
    from .estimation.pipeline import EstimationParams

    return ProductionPipeline(EstimationParams(wheel_speed=EdgeSpeedParams(tooth_count=config.wheel_teeth)))
