"""The plant process's one configuration path: command-line flags or a mapping →
``PlantNodeConfig``, and the ``Plant`` a scenario describes.

``python -m plant_sim``, the rig's in-process path, the fault campaign and the
offline runner all build the emulated hardware through ``build_plant``.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from abs_common.errors import ConfigError
from abs_common.params import require_range
from abs_common.profile import CLASSIC, ProfileSettings, add_profile_arguments, profile_settings

from .model import Plant
from .scenario import Scenario

CLOCKS = ("lockstep", "realtime")


@dataclass(frozen=True, slots=True)
class PlantNodeConfig:
    """dt: plant step, s. clock: lockstep or realtime. resend_after (lockstep): s
    before a sensor frame is sent again. peer_timeout: s without any answer before
    the run gives up (PeerMissing). busy_wait: realtime spin before each deadline, s.
    deenergise_after: s. A command older than its timeout (3 cycles) is detected at
    once (counted, flagged) and its duties held, as a solenoid driver holds its
    output; older than ``deenergise_after`` the solenoids are de-energised (inlet
    open, outlet closed), as the hydraulic unit's watchdog would. At least the timeout.
    profile: the bus profile and its keys (``abs_common.profile``; classic by default).
    """

    dt: float = 1e-3
    clock: str = "lockstep"
    resend_after: float = 0.1
    peer_timeout: float = 10.0
    busy_wait: float = 0.0
    deenergise_after: float = 0.02
    profile: ProfileSettings = CLASSIC

    def __post_init__(self) -> None:
        require_range("dt", self.dt, 1e-4, 0.02)
        if self.clock not in CLOCKS:
            raise ConfigError("clock", f"one of {', '.join(CLOCKS)}", self.clock)
        require_range("resend_after", self.resend_after, 0.0, 60.0, low_open=True)
        require_range("peer_timeout", self.peer_timeout, 0.0, 3600.0, low_open=True)
        require_range("busy_wait", self.busy_wait, 0.0, self.dt)
        require_range("deenergise_after", self.deenergise_after, 0.0, 10.0)
        if not isinstance(self.profile, ProfileSettings):
            raise ConfigError("profile", "a ProfileSettings (abs_common.profile.profile_settings)", self.profile)


_FIELDS = {f.name for f in fields(PlantNodeConfig)}


def add_plant_arguments(parser: argparse.ArgumentParser) -> None:
    """The plant's own flags (python-can's bus flags are added by the caller)."""
    parser.add_argument("--dt", type=float, default=1e-3, help="plant step, s, in [0.0001, 0.02] (default 0.001)")
    parser.add_argument("--clock", choices=CLOCKS, default="realtime",
                        help="lockstep: advance only on the ECU's answer; realtime (default): own clock")
    parser.add_argument("--peer-timeout", type=float, default=10.0,
                        help="give up when the ECU has not answered for this long, s")
    parser.add_argument("--busy-wait-us", type=float, default=0.0, help="realtime: spin before each deadline, µs")
    add_profile_arguments(parser)


def plant_node_config(source: argparse.Namespace | Mapping[str, Any]) -> PlantNodeConfig:
    """``PlantNodeConfig`` from parsed flags (``add_plant_arguments``) or a mapping of its fields.

    Raises:
        ConfigError: an unknown key or a value out of its range, named.
    """
    if isinstance(source, argparse.Namespace):
        return PlantNodeConfig(dt=source.dt, clock=source.clock, peer_timeout=source.peer_timeout,
                               busy_wait=source.busy_wait_us * 1e-6, profile=profile_settings(source))
    for key in source:
        if key not in _FIELDS:
            raise ConfigError(f"plant.{key}", f"one of {', '.join(sorted(_FIELDS))}")
    values = dict(source)
    if "profile" in values:
        values["profile"] = profile_settings(values["profile"])
    return PlantNodeConfig(**values)


def build_plant(scenario: Scenario) -> Plant:
    """The emulated hardware of ``scenario``, at its initial state."""
    return Plant(scenario.plant)
