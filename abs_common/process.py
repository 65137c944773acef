"""What both process shells do alike: logging, stop signals, the summary file."""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
import threading
from pathlib import Path
from typing import Any


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--summary", metavar="FILE", help="write counters and statistics as JSON on exit")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")


def setup_logging(verbose: int, name: str) -> None:
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, stream=sys.stderr, format=f"%(asctime)s {name} %(levelname)s %(message)s")


def stop_on_signals() -> threading.Event:
    """An Event set by SIGINT or SIGTERM, so loops end cleanly and logs are flushed."""
    stop = threading.Event()

    def _handler(signum: int, frame: Any) -> None:  # noqa: ARG001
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
