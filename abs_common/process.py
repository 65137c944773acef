"""What both process shells do alike: logging, stop signals, the summary file."""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import math
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .errors import ConfigError

PARENT_ENV = "ABS_HIL_PARENT_PID"
"""Set by ``abs-hil run`` for its children: they end when it does (``die_with_parent``)."""

_PR_SET_PDEATHSIG = 1


class ErrorLog:
    """An error in a loop, logged once with its traceback, then every ``every``-th time
    with the count, so an error on every pass cannot flood the log."""

    def __init__(self, logger: logging.Logger, every: int = 1000) -> None:
        self.logger = logger
        self.every = every
        self.counts: dict[str, int] = {}

    def report(self, where: str, message: str, *args: object) -> None:
        """Log ``message % args`` (with the current exception) the first time ``where`` fails."""
        n = self.counts.get(where, 0) + 1
        self.counts[where] = n
        if n == 1:
            self.logger.exception(message + " (logged once; later ones are counted)", *args)
        elif n % self.every == 0:
            self.logger.error("%s has failed %d times so far", where, n)


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--summary", metavar="FILE", help="write counters and statistics as JSON on exit")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")


def add_realtime_arguments(parser: argparse.ArgumentParser) -> None:
    """The loop's real-time measures (abs_common.rt); the defaults need no root."""
    group = parser.add_argument_group("real-time measures (timer slack 1 ns, gc.freeze and mlockall by default)")
    group.add_argument("--sched", choices=("other", "fifo", "rr"), help="scheduling policy (fifo/rr need privilege)")
    group.add_argument("--priority", type=int, help="priority for fifo/rr, 1–99 (default 50)")
    group.add_argument("--cpu", type=int, help="pin the process to this CPU")


def apply_realtime_from_args(args: argparse.Namespace, name: str) -> dict[str, list[str]]:
    """Apply the measures after start-up (so gc.freeze keeps the start-up objects out of
    later collections); log what the OS refused. Returns both lists for the summary."""
    from .rt import apply_realtime

    applied, refused = apply_realtime(sched=getattr(args, "sched", None), priority=getattr(args, "priority", None),
                                      cpu=getattr(args, "cpu", None))
    log = logging.getLogger(f"abs_hil.{name}")
    for item in applied:
        log.info("applied: %s", item)
    for item in refused:
        log.warning("refused: %s", item) if getattr(args, "sched", None) else log.info("refused: %s", item)
    return {"settings_applied": applied, "settings_refused": refused}


def stop_process(proc: subprocess.Popen[Any], timeout: float = 10.0) -> int:
    """SIGTERM (a clean stop: logs flushed, safe command sent), then SIGKILL after
    ``timeout`` s; returns the exit code."""
    if proc.poll() is None:
        proc.terminate()
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def setup_logging(verbose: int, name: str) -> None:
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, stream=sys.stderr, format=f"%(asctime)s {name} %(levelname)s %(message)s")


class StopEvent(threading.Event):
    """An Event that remembers the name of the signal that set it (``signal``)."""

    signal: str | None = None


def stop_on_signals() -> StopEvent:
    """An Event set by SIGINT or SIGTERM, so loops end cleanly and logs are flushed;
    its ``signal`` names the signal."""
    stop = StopEvent()

    def _handler(signum: int, frame: Any) -> None:
        if stop.signal is None:
            stop.signal = signal.Signals(signum).name
        stop.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return stop


def json_clean(value: Any) -> Any:
    """NaN and inf → None, recursively, for strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): json_clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_clean(v) for v in value]
    return value


def write_json(path: str | Path | None, data: dict[str, Any]) -> None:
    """Strict JSON (NaN → null), written to a temporary file and renamed: a reader
    never sees half a file."""
    if path:
        tmp = Path(f"{path}.tmp")
        tmp.write_text(json.dumps(json_clean(data), indent=2) + "\n")
        tmp.replace(path)


def die_with_parent() -> None:
    """In a child of ``abs-hil run`` (``ABS_HIL_PARENT_PID`` set): ask the kernel for SIGTERM
    when the parent dies (prctl PR_SET_PDEATHSIG), so a SIGKILLed parent leaves no child
    running; the child's own SIGTERM handler then stops it cleanly. If the parent is
    already gone, stop now. Does nothing elsewhere or off Linux."""
    expected = os.environ.get(PARENT_ENV)
    if not expected or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != expected:          # the parent died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def log_suffixes() -> tuple[str, ...]:
    """The log file extensions python-can both writes (``can.Logger``) and reads back
    (``can.LogReader``), optionally ``.gz``: the rig reads its log back to account for
    every frame. MF4 only where asammdf is installed."""
    import importlib.util

    from can.io.logger import MESSAGE_WRITERS
    from can.io.player import MESSAGE_READERS

    both = set(MESSAGE_WRITERS) & set(MESSAGE_READERS)
    if importlib.util.find_spec("asammdf") is None:
        both.discard(".mf4")
    return tuple(sorted(both))


def check_output_path(option: str, path: str | os.PathLike[str] | None,
                      suffixes: Iterable[str] | None = None) -> Path | None:
    """Check before a run that ``path`` can be written: its folder exists and is writable,
    it is not a folder itself, not under /proc or /sys, and (``suffixes``) its extension
    is one of them. Returns the path (None for None).

    Raises:
        ConfigError: naming ``option`` and the path, with what is expected.
    """
    if path is None:
        return None
    target = Path(path)
    if suffixes is not None:
        allowed = tuple(suffixes)
        name = target.name[:-3] if target.name.endswith(".gz") else target.name
        suffix = Path(name).suffix.lower()
        if suffix not in allowed:
            raise ConfigError(option, f"a file ending in {', '.join(allowed)}", str(path))
    resolved = target.resolve()
    if resolved.parts[:2] in (("/", "proc"), ("/", "sys")):
        raise ConfigError(option, "a file outside /proc and /sys", str(path))
    if resolved.is_dir():
        raise ConfigError(option, "a file, not a folder", str(path))
    folder = resolved.parent
    if not folder.is_dir():
        raise ConfigError(option, f"a file in an existing folder ({folder} does not exist)", str(path))
    if not os.access(folder, os.W_OK | os.X_OK) or (resolved.exists() and not os.access(resolved, os.W_OK)):
        raise ConfigError(option, "a path this user can write", str(path))
    return target
