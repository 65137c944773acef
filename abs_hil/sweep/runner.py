"""The sweep on Dask distributed: the cluster, the tasks, their results as rows.

One task per scenario computes its ideal stop (``cells.ideal_of``); one task per cell
depends on it and runs the stop in the worker's child process (``child.CellProcess``)
within the cell's time limit. Results come back in completion order
(``distributed.as_completed``); a task that raised, whose child was killed or died, or
that Dask gave up on (``KilledWorker``: its workers died ``allowed-failures`` times)
becomes a row with its error. A worker that dies has its tasks rerun elsewhere by Dask.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, TextIO

from abs_common.errors import ConfigError

from .cells import Cell, cell_request, error_text, ideal_of, make_row

CONNECT_TIMEOUT = 30.0
"""s to reach a given scheduler, and to wait for its workers."""


# --------------------------------------------------------------------------- on the workers

def _worker_address() -> str | None:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except ValueError:
        return None


def ideal_task(scenario_toml: str) -> dict[str, Any]:
    """The scenario's ideal stop (runs in the worker's thread: it takes milliseconds)."""
    return ideal_of(scenario_toml)


def cell_task(request: dict[str, Any], ideal: dict[str, Any], time_limit: float) -> dict[str, Any]:
    """Run a cell in this worker's child process within ``time_limit`` s."""
    from .child import CellCrashed, CellTimeout, worker_process

    started = time.perf_counter()
    try:
        outcome = worker_process().run(request, time_limit)
    except (CellTimeout, CellCrashed) as exc:
        outcome = {"error": error_text(exc)}
    return {"outcome": outcome, "ideal": ideal, "worker": _worker_address(), "wall": time.perf_counter() - started}


def warm_worker() -> dict[str, Any]:
    """Start this worker's child process now (its imports take a second); its pid and the
    project this worker imports."""
    from .child import worker_process
    from .provenance import project_identity

    process = worker_process()
    if process.pid is None:
        process.start()
    return {"pid": os.getpid(), "child_pid": process.pid, **project_identity()}


# --------------------------------------------------------------------------- the cluster

def default_workers() -> int:
    """One worker per core this process may use: Dask's own count (``dask.system.cpu_count``:
    the host's cores, limited by the CPU affinity and a cgroup quota, as in a container)."""
    from dask.system import cpu_count

    return cpu_count()


@contextmanager
def open_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A Dask client: on an embedded LocalCluster of ``workers`` processes (default: the
    cores), one thread each, or on the scheduler at ``scheduler`` (then wait for at least
    ``workers`` workers, default 1). Closed (and the LocalCluster stopped) on every exit path.

    Raises:
        ConfigError: the scheduler cannot be reached or cannot import the project, or its
            workers do not come.
    """
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError("--scheduler", "the address of a running Dask scheduler (tcp://HOST:8786)",
                              f"{scheduler} ({error_text(exc)})") from exc
    try:
        if scheduler is not None:
            try:
                client.run_on_scheduler(scheduler_identity)
            except Exception as exc:   # (whatever it raised, it cannot take our tasks)
                raise ConfigError("--scheduler", "a scheduler that imports abs_hil (start it where the project is "
                                  "installed: pip install -e .)", _cause(exc)) from exc
            try:
                client.wait_for_workers(workers or 1, timeout=CONNECT_TIMEOUT)
            except TimeoutError as exc:
                raise ConfigError("--workers", f"at most the workers connected to {scheduler} within "
                                  f"{CONNECT_TIMEOUT:g} s", workers or 1) from exc
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def scheduler_identity() -> dict[str, str]:
    """What the scheduler imports (it unpickles the task graph, so it needs the project too)."""
    from .provenance import project_identity

    return project_identity()


def _cause(exc: BaseException) -> str:
    cause = exc.__cause__ or exc.__context__
    return error_text(exc) + (f" ({error_text(cause)})" if cause is not None else "")


def warm_up(client: Any) -> dict[str, dict[str, Any]]:
    """Check that every worker imports the project, and start each worker's
    child process (a task pinned to each worker, in its thread: not on its event loop).
    Returns what each worker imports, by address.

    Raises:
        ConfigError: a worker cannot import the project (it needs ``pip install -e .``).
    """
    token = uuid.uuid4().hex[:8]
    addresses = sorted(client.scheduler_info()["workers"])
    futures = [client.submit(warm_worker, key=f"warm-{token}-{i}", workers=[address], allow_other_workers=False,
                             pure=False) for i, address in enumerate(addresses)]
    try:
        return dict(zip(addresses, client.gather(futures), strict=True))
    except Exception as exc:
        raise ConfigError("--scheduler", "workers that import abs_hil (install the project where each worker "
                          "runs: pip install -e .)", _cause(exc)) from exc


# --------------------------------------------------------------------------- the sweep

@dataclass
class SweepResult:
    """rows: those computed now. wall_time_s: first submission to last row. workers: at the start."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    wall_time_s: float = math.nan
    workers: int = 0


def run_cells(client: Any, cells: Sequence[Cell], scenarios: Mapping[str, str], context: Mapping[str, Any],
              *, dt: float, time_limit: float, on_row: Callable[[dict[str, Any]], None] | None = None,
              indices: Mapping[str, int] | None = None, priority: int = 0) -> SweepResult:
    """Run ``cells`` on ``client``'s cluster; each becomes one row, passed to ``on_row`` as it comes.

    ``scenarios``: TOML text by scenario file name. ``context``: the rows' provenance
    (cells.make_row). ``indices``: each scenario file's index in its family. ``priority``:
    Dask's task priority (higher first): a tuning run's small batches give 1, so they do not
    wait behind a sweep sharing the scheduler.
    """
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    result = SweepResult(workers=len(client.scheduler_info()["workers"]))
    started = time.perf_counter()
    needed = {cell.scenario_file for cell in cells}
    ideals = {name: client.submit(ideal_task, text, key=f"ideal-{token}-{name}", priority=priority + 10)
              for name, text in scenarios.items() if name in needed}
    futures = {}
    for i, cell in enumerate(cells):
        request = cell_request(cell, scenarios[cell.scenario_file], dt)
        future = client.submit(cell_task, request, ideals[cell.scenario_file], time_limit,
                               key=f"cell-{token}-{i}", priority=priority)
        futures[future] = cell
    try:
        for future in as_completed(list(futures)):
            cell = futures.pop(future)
            row_context = {**context, "index": (indices or {}).get(cell.scenario_file)}
            if future.status == "finished":
                answer = future.result()
                row = make_row(cell, outcome=answer["outcome"], ideal=answer["ideal"], context=row_context,
                               worker=answer["worker"], wall=answer["wall"])
            else:
                row = make_row(cell, outcome=None, ideal=None, context=row_context, error=_failure(future))
            future.release()
            result.rows.append(row)
            if on_row is not None:
                on_row(row)
    finally:
        if futures:
            client.cancel(list(futures), force=True)
        client.cancel(list(ideals.values()), force=True)
        result.wall_time_s = time.perf_counter() - started
    return result


def _failure(future: Any) -> str:
    if future.status == "cancelled":
        return "CancelledError: the cell was cancelled"
    try:
        exc = future.exception()
    except Exception as other:
        return error_text(other)
    return error_text(exc) if exc is not None else f"the cell ended {future.status}"


# --------------------------------------------------------------------------- progress

class Progress:
    """Rows done of the total on stderr: one line rewritten on a terminal, else a line every
    10 % or 30 s; then the last line."""

    def __init__(self, total: int, *, stream: TextIO | None = None, label: str = "sweep") -> None:
        self.total = total
        self.done = 0
        self.failed = 0
        self.label = label
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.started = time.perf_counter()
        self._last = 0.0
        self._last_step = -1

    def line(self) -> str:
        elapsed = time.perf_counter() - self.started
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else math.nan
        eta = f", {left:.0f} s left" if math.isfinite(left) and self.done < self.total else ""
        return (f"{self.label}: {self.done}/{self.total} rows, {self.failed} failed, {rate:.2f} stops/s, "
                f"{elapsed:.0f} s{eta}")

    def update(self, row: Mapping[str, Any]) -> None:
        self.done += 1
        self.failed += row.get("status") != "ok"
        now = time.perf_counter()
        step = int(10 * self.done / max(self.total, 1))
        if self.tty:
            if now - self._last >= 0.2 or self.done == self.total:
                self.stream.write("\r" + self.line() + "\x1b[K")
                self.stream.flush()
                self._last = now
        elif step != self._last_step or now - self._last >= 30.0:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._last, self._last_step = now, step

    def close(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K\n")
            self.stream.flush()
