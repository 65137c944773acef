"""Opening a CAN bus the way python-can users expect.

Flags are python-can's own (``can.cli.add_bus_arguments``: -i/--interface,
-c/--channel, -b/--bitrate, --fd, --timing, --bus-kwargs); anything not given
comes from python-can's configuration: the CAN_INTERFACE / CAN_CHANNEL /
CAN_BITRATE environment and the config files (~/can.conf, ./can.ini …).
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import socket
from pathlib import Path
from typing import Any

import can
import can.cli

from .errors import BusFault

log = logging.getLogger("abs_hil.bus")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's bus flags, unchanged."""
    can.cli.add_bus_arguments(parser)


def bus_config_from_namespace(namespace: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments for ``can.Bus`` that the flags set (the rest comes from
    python-can's configuration)."""
    config: dict[str, Any] = {}
    for key in ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing"):
        if key in namespace and getattr(namespace, key) is not None:
            config[key] = getattr(namespace, key)
    if "bus_kwargs" in namespace:
        config.update(namespace.bus_kwargs)
    return config


def open_bus(config: dict[str, Any] | None = None, **overrides: Any) -> can.BusABC:
    """``can.Bus(**config, **overrides)``, with a clear error when it fails.

    Raises:
        BusFault: the interface cannot be opened; the message names the settings
            python-can resolved and the reason.
    """
    settings = {**(config or {}), **overrides}
    try:
        return can.Bus(**settings)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        shown = {k: v for k, v in settings.items() if k != "bus_kwargs"}
        hint = ""
        if not settings.get("interface") and not os.environ.get("CAN_INTERFACE"):
            hint = " (no interface given: pass -i/--interface or set CAN_INTERFACE)"
        raise BusFault(f"cannot open CAN bus {shown or '(from python-can configuration)'}: {exc}{hint}") from exc


def socketcan_available() -> bool:
    """True if this kernel has SocketCAN (AF_CAN raw sockets)."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return False
    try:
        with socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW):
            return True
    except OSError:
        return False


def interface_up(name: str) -> bool:
    """True if the network interface ``name`` exists and is up (IFF_UP)."""
    flags = Path("/sys/class/net") / name / "flags"
    try:
        return bool(int(flags.read_text().strip(), 16) & 0x1)
    except (OSError, ValueError):
        return False


def vcan_ready(channel: str = "vcan0") -> bool:
    """True if ``channel`` is up and SocketCAN works: the rig can run on it."""
    return interface_up(channel) and socketcan_available()


# errno values that mean the interface itself is gone or down: reopen the bus.
_GONE = {errno.ENODEV, errno.ENETDOWN, errno.ENXIO, errno.EBADF, errno.ENETUNREACH}


class SupervisedBus:
    """A python-can bus that survives its interface going away.

    An error whose errno says the interface is gone or down (vcan0 deleted, a USB
    adapter unplugged) closes the bus and reopens it from the same settings, with
    exponential backoff from ``first_retry`` to ``max_retry`` seconds; meanwhile
    ``recv`` waits and returns None and ``send`` raises ``can.CanError`` (the nodes
    count it as a bus fault and keep their loop's timing). Other errors (ENOBUFS: the
    transmit queue is full) are counted and re-raised; the bus stays open. Only
    ``send``, ``recv`` and ``shutdown`` are used by the nodes, and that is all this
    offers; ``faults``, ``reopens`` and ``down`` report what happened.
    """

    def __init__(self, config: dict[str, Any] | None = None, *, first_retry: float = 0.001,
                 max_retry: float = 0.5, clock=None, **overrides: Any) -> None:
        import time

        self._settings = {**(config or {}), **overrides}
        self._clock = clock or time.monotonic
        self._sleep = time.sleep
        self.first_retry = first_retry
        self.max_retry = max_retry
        self.faults = 0
        self.reopens = 0
        self._bus: can.BusABC | None = open_bus(self._settings)
        self._backoff = first_retry
        self._retry_at = 0.0
        self._closed = False

    @property
    def down(self) -> bool:
        return self._bus is None

    def _fault(self, exc: Exception) -> None:
        self.faults += 1
        code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
        if code in _GONE and self._bus is not None:
            log.warning("CAN interface lost (%s): reopening with backoff", exc)
            try:
                self._bus.shutdown()
            except Exception:   # the interface is gone: nothing to close cleanly
                log.debug("shutdown of the lost bus failed", exc_info=True)
            self._bus = None
            self._backoff = self.first_retry
            self._retry_at = self._clock() + self._backoff

    def _ensure(self) -> can.BusABC | None:
        if self._bus is None and not self._closed and self._clock() >= self._retry_at:
            try:
                self._bus = open_bus(self._settings)
                self.reopens += 1
                log.warning("CAN interface back: bus reopened (%d so far)", self.reopens)
            except BusFault:
                self._backoff = min(self._backoff * 2.0, self.max_retry)
                self._retry_at = self._clock() + self._backoff
        return self._bus

    def recv(self, timeout: float | None = None) -> can.Message | None:
        bus = self._ensure()
        if bus is None:
            wait = max(0.0, min(timeout if timeout is not None else self.max_retry,
                                self._retry_at - self._clock()))
            if wait:
                self._sleep(wait)
            return None
        try:
            return bus.recv(timeout)
        except (can.CanError, OSError) as exc:
            self._fault(exc)
            return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        bus = self._ensure()
        if bus is None:
            raise can.CanOperationError("CAN interface down: frame not sent (reopening)")
        try:
            bus.send(msg, timeout)
        except (can.CanError, OSError) as exc:
            self._fault(exc)
            raise can.CanOperationError(f"send failed: {exc}") from exc

    def shutdown(self) -> None:
        self._closed = True
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None
