"""Opening a CAN bus the way python-can users expect.

Flags are python-can's own (``can.cli.add_bus_arguments``: -i/--interface,
-c/--channel, -b/--bitrate, --fd, --timing, --bus-kwargs); anything not given
comes from python-can's configuration: the CAN_INTERFACE / CAN_CHANNEL /
CAN_BITRATE environment and the config files (~/can.conf, ./can.ini …).
"""

from __future__ import annotations

import argparse
import os
import socket
from pathlib import Path
from typing import Any

import can
import can.cli

from .errors import BusFault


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
