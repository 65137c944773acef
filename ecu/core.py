"""What the ECU computes from what it measures: one pure step, shared by the ECU
process (``ecu.node``) and the offline runner (``abs_hil.sim``), so the two cannot
drift apart.

``EcuCore.step(reading, dt, hint_fresh=...)`` takes the decoded sensor values and
returns the valve command: base braking below the stop speed (PASSIVE), else the
controller's step (ACTIVE) on the slip target the core chooses:

``slip_target = "hint"``
    the bench's SlipTarget hint while it is fresh; when it is lost (older than its
    timeout: the caller says so with ``hint_fresh``), the ECU's own online estimate
    (``ecu.slip_estimator``), which runs in the background on every step so that it
    is warm when needed; back to the hint when it returns.
``slip_target = "estimate"``
    the online estimate always; the hint is ignored.

At a switch between the two sources the target moves to the new source's value at
no more than ``switch_rate`` (1/s), then follows it: the valve command sees no step.

With the production sensor preset a measurement pipeline (``ecu.estimation.pipeline``)
comes first: it turns the ``ProductionReading`` into ω̂, x̂2 and v̂, which the slip-target
estimator and the controller get instead of the bench's values. Before the brake (the
lead-in, while the pipeline calibrates) the core is PASSIVE; during a spin-up release
the release's valves go out and the controller is not stepped (docs/estimation.md), a
probe's (an ECU started during a stop, v̂ not known yet) even below the stop speed.
The sensor plausibility checks (``ecu.plausibility``) run on every braking step with a
fresh reading, after the slip-target estimator (whose friction observer they read) and
before the controller; a confirmed fault latches the core in FAILSAFE (base braking, the
command's mode FAILSAFE, ``fault`` the DTC) until ``reset`` (a restarted ECU). They only
read: without a fault the commands are those of a core without them, bit for bit.

The core never reads a clock or a socket; the node shell decides, with
``ecu.supervisor``, whether a step runs at all.
"""

from __future__ import annotations

from typing import Any

from abs_common.errors import ConfigError
from abs_common.frames import BASE_BRAKING, ProductionReading, SensorReading, SlipTargetHint, ValveCommand
from abs_common.params import require_range
from abs_common.wire import AbsMode

from .base import Controller, ControllerDiagnostics, ControllerInput
from .estimation.pipeline import ProductionPipeline
from .plausibility import PlausibilityMonitor
from .slip_estimator import SLIP_TARGET_MODES, SlipTargetEstimator

PASSIVE_COMMAND = ValveCommand(1.0, 0.0, AbsMode.PASSIVE)
"""Below the stop speed the ABS hands back to base braking."""

RESYNC_SAMPLES = 3
"""More fresh-sample periods than this since the last step (the sensor timeout's 3 cycles):
the supervisor held the pressure or braked on its own meanwhile, so the plausibility checks
start their evidence afresh (``PlausibilityMonitor.resync``)."""

FAILSAFE_COMMAND = BASE_BRAKING
"""A confirmed sensor fault: ABS off, base braking (inlet open, outlet closed), mode FAILSAFE."""


class EcuCore:
    """The controller, the slip target it is given and the stop-speed rule.

    ``stop_speed``: below this reference speed (m/s) the ABS is passive.
    ``default_slip_target``: used until the first hint with a target arrives.
    ``estimator``: the online slip-target estimator (run on every step); None in hint mode
    gives a core without the fallback (the acceptance tests' fixed-pressure stops).
    ``switch_rate``: the largest change of the target per second at a change of source.
    ``pipeline``: the production preset's measurement pipeline (``ecu.estimation``: ω from
    edges, calibrated pressure, v̂, the spin-up releases); None for the ideal preset, whose
    ``SensorReading`` goes to the controller as it is.
    ``plausibility``: the sensor plausibility checks (``ecu.plausibility``; they read the
    estimator's friction observer, so they need ``estimator``); None: no checks.

    Raises:
        ConfigError: a value out of its range or an unknown slip-target mode.
    """

    def __init__(self, controller: Controller, estimator: SlipTargetEstimator | None = None, *,
                 stop_speed: float = 1.0,
                 default_slip_target: float = 0.1, slip_target: str = "hint", switch_rate: float = 2.0,
                 pipeline: ProductionPipeline | None = None,
                 plausibility: PlausibilityMonitor | None = None) -> None:
        require_range("stop_speed", stop_speed, 0.0, 50.0)
        require_range("default_slip_target", default_slip_target, 0.0, 1.0, low_open=True)
        require_range("switch_rate", switch_rate, 0.0, 1e3, low_open=True)
        if slip_target not in SLIP_TARGET_MODES:
            raise ConfigError("slip_target", f"one of {', '.join(SLIP_TARGET_MODES)}", slip_target)
        if estimator is None and slip_target == "estimate":
            raise ConfigError("estimator", "an online slip-target estimator for slip_target = estimate")
        self.controller = controller
        self.estimator = estimator
        self.stop_speed = stop_speed
        self.default_slip_target = default_slip_target
        self.mode = slip_target
        self.switch_rate = switch_rate
        self.pipeline = pipeline
        if plausibility is not None and estimator is None:
            raise ConfigError("plausibility", "an online slip-target estimator (its friction observer) beside it")
        self.plausibility = plausibility
        if slip_target == "estimate":
            # A controller that looks its friction curve up from the hint must stop doing so:
            # an estimated target can equal a table value by chance.
            ignore = getattr(controller, "ignore_surface_hint", None)
            if callable(ignore):
                ignore()
        self.reset()

    @property
    def name(self) -> str:
        return self.controller.name

    def reset(self) -> None:
        """A new stop: the controller and the estimator forget their state, the hint its value."""
        self.controller.reset()
        if self.estimator is not None:
            self.estimator.reset()
        if self.pipeline is not None:
            self.pipeline.reset()
        if self.plausibility is not None:
            self.plausibility.reset()
        self.fault = 0                                    # a confirmed plausibility fault's Dtc (latched)
        self._inlet = 1.0                                 # the duties that act over the next sample's step
        self._outlet = 0.0
        self.measured: SensorReading | None = None       # what the last step measured (ω̂, x̂2, v̂)
        self.slip_target = self.default_slip_target      # the bench's newest target
        self.surface_code = 0
        self.steps = 0
        self.source = self.mode                          # "hint" or "estimate": what the target follows now
        self.target_used = self.default_slip_target      # what the controller was given at the last step
        self._blending = False
        self.fallbacks = 0                               # switches from the hint to the estimate

    def hint(self, hint: SlipTargetHint) -> None:
        """A fresh SlipTarget frame: its target (0 = no hint yet, keep the current one)."""
        if hint.slip_target > 0.0:
            self.slip_target = hint.slip_target
            self.surface_code = hint.surface_code

    def step(self, reading: SensorReading | ProductionReading, dt: float, *, hint_fresh: bool = True,
             samples: int = 1) -> ValveCommand:
        """One step on ``reading``; the command carries ACTIVE or PASSIVE. ``hint_fresh``:
        the bench's hint is not older than its timeout (the caller's receive health knows).

        Without a measurement pipeline ``reading`` is the bench's ``SensorReading``; with one
        (the production preset) whatever the pipeline reads (a ``ProductionReading``), and
        ``samples`` the plant's sample periods since the previous fresh reading (0: the same
        reading again), the pipeline's time base.

        ``samples`` (either preset): 0 says the reading is the last one again (a step on the
        last valid values), which the plausibility checks skip.

        A confirmed plausibility fault returns ``FAILSAFE_COMMAND`` from then on (``fault``).

        Raises:
            ValueError: the controller returned duties outside [0, 1] (a defect the
                node's loop boundary turns into FAILSAFE); a ProductionReading without a
                pipeline.
        """
        if self.fault:
            return FAILSAFE_COMMAND
        if self.pipeline is not None:
            out = self._step_estimated(reading, dt, hint_fresh, samples)
        else:
            if isinstance(reading, ProductionReading):
                raise ValueError("a ProductionReading needs a core with a measurement pipeline "
                                 "(ecu.config: sensors = production)")
            self.measured = reading
            if reading.vehicle_speed < self.stop_speed:
                out = PASSIVE_COMMAND
            else:
                target, code = self._target(reading, dt, hint_fresh)
                monitor = self._checking(samples)
                if monitor is not None and self._latched(self._check_ideal(monitor, reading, dt * samples)):
                    return FAILSAFE_COMMAND
                out = self._control(reading, target, code, dt)
        self._inlet = out.inlet_duty
        self._outlet = out.outlet_duty
        return out

    def _checking(self, samples: int) -> PlausibilityMonitor | None:
        """The plausibility monitor if this step brings a sample (``samples`` > 0), restarted
        on its evidence after a gap the supervisor bridged; None: no check this step."""
        monitor = self.plausibility
        if monitor is None or samples <= 0:
            return None
        if samples > RESYNC_SAMPLES:
            monitor.resync()
        return monitor

    def _latched(self, fault: int) -> bool:
        """Keep a confirmed fault's DTC (0: none); True: the core fails safe from now on."""
        if fault:
            self.fault = fault
            return True
        return False

    def _check_ideal(self, monitor: PlausibilityMonitor, reading: SensorReading, h: float) -> int:
        """The plausibility checks on an ideal-preset sample: the DTC a confirmed fault gives, or 0."""
        estimator = self.estimator
        assert estimator is not None
        observer = estimator.observer
        return monitor.update(h, reading.wheel_speed, observer.wheel_acceleration, reading.chamber_pressure,
                              observer.wheel_cylinder_pressure, reading.vehicle_speed, observer.friction,
                              self._inlet, self._outlet)

    def _target(self, reading: SensorReading, dt: float, hint_fresh: bool) -> tuple[float, int]:
        """The slip target for this step and its surface code (0 unless it is the hint's):
        the estimator runs on every step; a change of source is rate-limited."""
        measurement = ControllerInput(reading.wheel_speed, reading.chamber_pressure, reading.vehicle_speed,
                                      self.slip_target, self.surface_code)
        estimator = self.estimator
        if estimator is None:
            estimate, source = self.slip_target, "hint"
        else:
            estimate = estimator.update(measurement, dt)
            source = "estimate" if self.mode == "estimate" or not hint_fresh else "hint"
        if source != self.source:
            if source == "estimate":
                self.fallbacks += 1
            self.source = source
            self._blending = True
        wanted = estimate if source == "estimate" else self.slip_target
        target = wanted
        if self._blending:
            limit = self.switch_rate * dt
            previous = self.target_used
            if abs(wanted - previous) > limit:
                target = previous + (limit if wanted > previous else -limit)
            else:
                self._blending = False
        self.target_used = target
        return target, (self.surface_code if source == "hint" else 0)

    def _control(self, reading: SensorReading, target: float, code: int, dt: float) -> ValveCommand:
        controller = self.controller
        out = controller.step(ControllerInput(reading.wheel_speed, reading.chamber_pressure, reading.vehicle_speed,
                                              target, code), dt)
        if not (0.0 <= out.inlet_duty <= 1.0 and 0.0 <= out.outlet_duty <= 1.0):
            raise ValueError(f"controller {controller.name} returned duties out of [0, 1]: {out!r}")
        self.steps += 1
        return out

    def _step_estimated(self, reading: Any, dt: float, hint_fresh: bool, samples: int) -> ValveCommand:
        """The production step: the pipeline's estimates, the lead-in passive, the
        releases' valves while one runs (the controller waits)."""
        pipeline = self.pipeline
        assert pipeline is not None
        measured = pipeline.measure(reading, dt, samples)
        self.measured = measured
        estimator = self.estimator
        if not pipeline.braking:
            # The lead-in: base braking (the driver has not braked); the friction observer
            # runs so that its history and filters are warm, and μ̂ feeds the bias.
            if estimator is not None:
                self._target(measured, dt, hint_fresh)
                observer = estimator.observer
                pipeline.friction(observer.friction, observer.wheel_cylinder_pressure)
            return PASSIVE_COMMAND
        if measured.vehicle_speed < self.stop_speed and not pipeline.probing:
            # (A probe release, an ECU started during a stop, runs below it: v̂ is not known yet.)
            return PASSIVE_COMMAND
        target, code = self._target(measured, dt, hint_fresh)
        if estimator is not None:
            observer = estimator.observer
            pipeline.friction(observer.friction, observer.wheel_cylinder_pressure)
            monitor = self._checking(samples)
            if monitor is not None:
                edges = pipeline.edges
                fault = monitor.update_edges(dt * samples, edges.new_edge, edges.wheel_speed, edges.mid,
                                             reading.wheel_edge_age, observer.wheel_acceleration,
                                             measured.chamber_pressure, observer.wheel_cylinder_pressure,
                                             observer.friction, reading.longitudinal_acceleration,
                                             self._inlet, self._outlet)
                if self._latched(fault):
                    return FAILSAFE_COMMAND
        override = pipeline.override
        if override is not None:
            self.steps += 1
            return override
        return self._control(measured, target, code, dt)

    def diagnostics(self) -> ControllerDiagnostics:
        return self.controller.diagnostics()
