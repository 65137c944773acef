"""Controllers by name, so the ECU process, the sim and the comparison pick them alike."""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

from abs_common.errors import ConfigError
from abs_common.params import PAPER_DELAY, DelaySchedule

from .base import Controller


def _ndo(gains: str, delay: DelaySchedule) -> Controller:
    from .ndo import PRESETS, NdoController

    if gains not in PRESETS:
        raise ConfigError("gains", f"one of {', '.join(PRESETS)}", gains)
    return NdoController(replace(PRESETS[gains], delay=delay))


FACTORIES: dict[str, Callable[[str, DelaySchedule], Controller]] = {"ndo": _ndo}


def make_controller(name: str, *, gains: str = "tuned", delay: DelaySchedule = PAPER_DELAY) -> Controller:
    """A new controller by name (``ndo`` …); ``delay`` is the T(t) the ECU is told.

    Raises:
        ConfigError: unknown name or gain preset.
    """
    factory = FACTORIES.get(name)
    if factory is None:
        raise ConfigError("controller", f"one of {', '.join(FACTORIES)}", name)
    return factory(gains, delay)
