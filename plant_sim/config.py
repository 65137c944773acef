"""The plant's configuration: parameters, surface schedule, disturbances, delay, initial state."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from abs_common.errors import ConfigError
from abs_common.params import NOMINAL, PAPER_DELAY, SURFACES, DelaySchedule, ModelParams, Surface, require_range


@dataclass(frozen=True, slots=True)
class Sine:
    """amplitude·sin(2π·frequency·t + phase); frequency in Hz, phase in rad."""

    amplitude: float
    frequency: float
    phase: float = 0.0

    def at(self, t: float) -> float:
        return self.amplitude * math.sin(2.0 * math.pi * self.frequency * t + self.phase)


def sum_of_sines(sines: tuple[Sine, ...], t: float) -> float:
    total = 0.0
    for s in sines:
        total += s.amplitude * math.sin(2.0 * math.pi * s.frequency * t + s.phase)
    return total


@dataclass(frozen=True, slots=True)
class SurfaceChange:
    """From time ``at`` (s) on, the road is ``surface``."""

    at: float
    surface: Surface


@dataclass(frozen=True, slots=True)
class PlantConfig:
    """Everything the emulated hardware needs; the controller knows none of it.

    d1: sines added to ω' (rad/s²). d2: sines added to x2' (Pa/s).
    initial_wheel_speed None means free rolling: vehicle_speed/Φ.
    initial_chamber_pressure: x2(0), Pa (the paper's 0.01 Pa).
    """

    params: ModelParams = NOMINAL
    surfaces: tuple[SurfaceChange, ...] = (SurfaceChange(0.0, SURFACES["dry"]),)
    d1: tuple[Sine, ...] = ()
    d2: tuple[Sine, ...] = ()
    delay: DelaySchedule = PAPER_DELAY
    initial_vehicle_speed: float = 40.26
    initial_wheel_speed: float | None = None
    initial_chamber_pressure: float = 0.01

    def __post_init__(self) -> None:
        if not self.surfaces:
            raise ConfigError("surfaces", "at least one [[surfaces]] entry")
        if self.surfaces[0].at != 0.0:
            raise ConfigError("surfaces[0].at", "0 (the first surface starts the run)", self.surfaces[0].at)
        for i in range(1, len(self.surfaces)):
            if not self.surfaces[i].at > self.surfaces[i - 1].at:
                raise ConfigError(f"surfaces[{i}].at", f"a time after surfaces[{i-1}].at = {self.surfaces[i-1].at}",
                                  self.surfaces[i].at)
        require_range("initial.vehicle_speed", self.initial_vehicle_speed, 0.0, 100.0, low_open=True)
        if self.initial_wheel_speed is not None:
            require_range("initial.wheel_speed", self.initial_wheel_speed, 0.0, 1000.0)
        require_range("initial.chamber_pressure", self.initial_chamber_pressure, 0.0, self.params.supply_pressure)

    def surface_at(self, t: float) -> Surface:
        current = self.surfaces[0].surface
        for change in self.surfaces:
            if change.at <= t:
                current = change.surface
            else:
                break
        return current
