"""Controllers by name, so the ECU process, the sim, the comparison and the sweep pick them alike.

    ndo   the paper's NDO adaptive controller (ecu/ndo.py)
    rule  Bosch-style threshold ABS (ecu/baselines/, one module each)
    smc   sliding-mode slip control with a delay predictor, over the inner pressure loop
    pi    gain-scheduled PI on the linearised slip dynamics
    lqr   LQR on the linearised hierarchical slip–pressure model

Every controller has gain presets (``presets(name)``): ``tuned`` (each one's original
tuning: the NDO's on the paper scenario, the baselines' by the coordinate descent of
docs/baselines.md) and ``family`` (the one protocol of docs/tuning-protocol.md on the
tuning family); the NDO also ``paper`` (the printed gains) and its ablations
(``family-no-rbf`` …, docs/ablation.md). A controller spec ``NAME:PRESET`` (``ndo:paper``)
names both; ``split_spec`` reads it.

What a controller may know (``information``):

    ecu     (default) only what the ECU process receives over the bus: the sensor frames and
            the hint's slip target. smc, pi and lqr never look a friction curve up by the
            hint's surface code or slip target (``ignore_surface_hint``); they use the friction
            their observer reveals, in both slip-target modes.
    oracle  today's known-friction variants of smc, pi and lqr: the true surface's Pacejka
            curve by the hint's surface code, or (a drawn scenario's own surfaces, all coded
            CUSTOM) by the hint's slip target among the scenario's curves. Hint mode only: in
            estimate mode the core makes every controller ignore the hint. Offline only,
            labelled in every row.

The NDO and the rule-based ABS use no surface knowledge: ``uses_surface_knowledge`` is false
for them and their ``oracle`` rows would equal their ``ecu`` rows. The slip target a
controller is given (the bench's hint, or the ECU's own online estimate) is chosen by the
ECU's core, ``ecu.core.EcuCore``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import replace
from typing import Any

from abs_common.errors import ConfigError
from abs_common.params import PAPER_DELAY, DelaySchedule, Params, Surface

from .base import Controller

INFORMATION = ("ecu", "oracle")
"""What a controller may know: ``ecu`` (the default: what the ECU receives) or ``oracle``."""

DEFAULT_GAINS = "tuned"
"""The preset a bare controller name gets."""

BASELINES = ("rule", "smc", "pi", "lqr")
"""The baselines' names: the keys of ``ecu.baselines.CONTROLLERS``, imported on first use."""

SURFACE_KNOWLEDGE = ("smc", "pi", "lqr")
"""The controllers that can use a known friction curve (``information = "oracle"``)."""


def _ndo_presets() -> Mapping[str, Params]:
    from .ndo import PRESETS

    return PRESETS


def _baseline_presets(name: str) -> Callable[[], Mapping[str, Params]]:
    def presets() -> Mapping[str, Params]:
        from .baselines import PRESETS

        return PRESETS[name]

    return presets


def _build_ndo(params: Params) -> Controller:
    from .ndo import NdoController

    return NdoController(params)  # type: ignore[arg-type]


def _build_baseline(name: str) -> Callable[[Params], Controller]:
    def build(params: Params) -> Controller:
        from .baselines import TYPES

        return TYPES[name](params)

    return build


FACTORIES: dict[str, tuple[Callable[[], Mapping[str, Params]], Callable[[Params], Controller]]] = {
    "ndo": (_ndo_presets, _build_ndo),
    **{name: (_baseline_presets(name), _build_baseline(name)) for name in BASELINES},
}
"""name → (its presets, its constructor from a Params)."""


def presets(name: str) -> tuple[str, ...]:
    """The gain presets of controller ``name``.

    Raises:
        ConfigError: unknown controller.
    """
    entry = FACTORIES.get(name)
    if entry is None:
        raise ConfigError("controller", f"one of {', '.join(FACTORIES)}", name)
    return tuple(entry[0]())


def split_spec(spec: str, default_gains: str = DEFAULT_GAINS) -> tuple[str, str]:
    """``NAME[:PRESET]`` → (name, preset), the preset ``default_gains`` when not given; both checked.

    Raises:
        ConfigError: unknown controller or preset.
    """
    name, _, gains = spec.partition(":")
    gains = gains or default_gains
    known = presets(name)
    if gains not in known:
        raise ConfigError("gains", f"a preset of {name}: {', '.join(known)}", gains)
    return name, gains


def uses_surface_knowledge(name: str) -> bool:
    """Whether ``oracle`` changes what controller ``name`` does."""
    return name in SURFACE_KNOWLEDGE


def oracle_runs(name: str, slip_target: str) -> bool:
    """Whether an ``oracle`` run of controller ``name`` in ``slip_target`` mode is a run of its
    own: only for a controller that uses surface knowledge, and only in hint mode (in estimate
    mode the core makes every controller ignore the hint, so it would equal the ``ecu`` run).
    Every comparison, sweep and table applies this one rule."""
    return uses_surface_knowledge(name) and slip_target == "hint"


def information_label(information: str) -> str:
    """What every table adds to an oracle row's name: `` (oracle)``; nothing for ``ecu``."""
    return " (oracle)" if information == "oracle" else ""


def controller_params(name: str, gains: str = DEFAULT_GAINS, *, delay: DelaySchedule = PAPER_DELAY,
                      values: Mapping[str, Any] | None = None) -> Params:
    """The Params of controller ``name`` at preset ``gains``, told ``delay``, with ``values``
    changed (a key ``pressure.bandwidth`` sets a field of the nested inner pressure loop).

    Raises:
        ConfigError: unknown controller, preset or key, or a value out of its range.
    """
    split_spec(f"{name}:{gains}")
    params = FACTORIES[name][0]()[gains]
    params = replace(params, delay=delay)
    if values:
        plain: dict[str, Any] = {}
        nested: dict[str, dict[str, Any]] = {}
        for key, value in values.items():
            head, dot, tail = key.partition(".")
            if dot:
                nested.setdefault(head, {})[tail] = value
            else:
                plain[key] = value
        params = params.with_values(plain)
        for head, inner in nested.items():
            if head != "pressure" or not hasattr(params, head):
                raise ConfigError(f"{name}.{head}", "keys of this controller's own fields, or pressure.KEY "
                                  "for its inner pressure loop")
            params = replace(params, **{head: getattr(params, head).with_values(inner)})
    return params


def preset_digest(name: str, gains: str = DEFAULT_GAINS, values: Mapping[str, Any] | None = None) -> str:
    """A short hash (16 hex digits of SHA-256) of the values of controller ``name``'s preset
    ``gains`` with ``values`` changed (the repr of ``controller_params``): a sweep row records
    it, so that rows of a preset whose values have changed since are never taken for this
    preset's on resume.

    Raises:
        ConfigError: unknown controller or preset.
    """
    return hashlib.sha256(repr(controller_params(name, gains, values=values)).encode()).hexdigest()[:16]


def make_controller(name: str, *, gains: str = DEFAULT_GAINS, delay: DelaySchedule = PAPER_DELAY,
                    information: str = "ecu", values: Mapping[str, Any] | None = None,
                    surfaces: Iterable[Surface] = ()) -> Controller:
    """A new controller by name (``ndo``, ``rule``, ``smc``, ``pi``, ``lqr``) at gain preset
    ``gains`` (``values`` changed, as ``controller_params``); ``delay`` is the T(t) the ECU is
    told; ``information``: ``ecu`` (default, no surface knowledge) or ``oracle`` (the table's
    curves and ``surfaces``, a scenario's own, found by the hint).

    Raises:
        ConfigError: unknown name, gain preset, information or key.
    """
    if information not in INFORMATION:
        raise ConfigError("information", f"one of {', '.join(INFORMATION)}", information)
    params = controller_params(name, gains, delay=delay, values=values)
    controller = FACTORIES[name][1](params)
    if information == "ecu":
        ignore = getattr(controller, "ignore_surface_hint", None)
        if callable(ignore):
            ignore()
    else:
        known = tuple(surfaces)
        know = getattr(controller, "know_surfaces", None)
        if known and callable(know):
            know(known)
    return controller
