"""A process's real-time settings, applied one by one and reported, never raised.

Each setting is a request to the OS; the OS may refuse it (SCHED_FIFO and
mlockall without privilege, an affinity to a CPU this process may not use). A
timing figure means little without knowing which settings held, so
:func:`apply_realtime` returns what was applied and what was refused, with the
reason, for the report to print beside the numbers::

    applied, refused = apply_realtime(sched="fifo", priority=80, cpu=1)

The defaults are the settings that need no privilege and measure best without
root: timer slack 1 ns (the kernel's default 50 µs slack is most of a plain
sleep's lateness), gc.freeze() after start-up, and mlockall where the memlock
limit allows it. The scheduling class stays the OS default unless asked for.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys

__all__ = ["apply_realtime", "SCHED_POLICIES", "PR_SET_TIMERSLACK", "PR_GET_TIMERSLACK",
           "timer_slack_ns", "MCL_CURRENT", "MCL_FUTURE", "MCL_ONFAULT"]

PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
MCL_CURRENT = 1
MCL_FUTURE = 2
MCL_ONFAULT = 4          # Linux ≥ 4.4: lock pages as they are touched, do not fault everything in now

SCHED_POLICIES = {
    "other": getattr(os, "SCHED_OTHER", 0),
    "fifo": getattr(os, "SCHED_FIFO", 1),
    "rr": getattr(os, "SCHED_RR", 2),
}

_libc: ctypes.CDLL | None = None


def _c() -> ctypes.CDLL:
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    return _libc


def timer_slack_ns() -> int | None:
    """This thread's current timer slack, ns (None where prctl is unavailable)."""
    try:
        value = _c().prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    except (OSError, AttributeError):
        return None
    return value if value >= 0 else None


def _errno_text() -> str:
    err = ctypes.get_errno()
    return f"{os.strerror(err)} (errno {err})" if err else "failed"


def apply_realtime(sched: str | None = None, priority: int | None = None, cpu: int | list[int] | None = None,
                   timer_slack_ns: int | None = 1, lock_memory: bool = True,
                   freeze_gc: bool = True) -> tuple[list[str], list[str]]:
    """Apply each requested setting to this process (thread, for the timer slack);
    returns ``(applied, refused)``, each a list of one-line descriptions.

    sched: None (leave as is), "other", "fifo" or "rr"; priority: 1–99 for fifo/rr
    (default 50). cpu: a CPU number or list to pin this process to (None: leave).
    timer_slack_ns: PR_SET_TIMERSLACK value (None: leave; the kernel's default is
    50 000 ns). lock_memory: mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT), plain
    MCL_CURRENT | MCL_FUTURE on a kernel without MCL_ONFAULT. freeze_gc: a full
    collection, then gc.freeze(), so later collections skip every start-up object.

    Never raises for a refused setting; an invalid argument (an unknown policy
    name) is reported as refused too.
    """
    applied: list[str] = []
    refused: list[str] = []
    linux = sys.platform.startswith("linux")

    if sched is not None:
        name = sched.lower()
        policy = SCHED_POLICIES.get(name)
        if policy is None:
            refused.append(f"sched {sched}: unknown policy (expected one of {', '.join(SCHED_POLICIES)})")
        elif not hasattr(os, "sched_setscheduler"):
            refused.append(f"sched {name}: os.sched_setscheduler not available on this platform")
        else:
            prio = 0 if name == "other" else (50 if priority is None else int(priority))
            try:
                os.sched_setscheduler(0, policy, os.sched_param(prio))
                applied.append(f"sched {name}" + (f" priority {prio}" if name != "other" else ""))
            except (OSError, ValueError) as exc:
                why = "not permitted (needs root or CAP_SYS_NICE / an RLIMIT_RTPRIO)" \
                    if isinstance(exc, PermissionError) else str(exc)
                refused.append(f"sched {name} priority {prio}: {why}")
    elif priority is not None:
        refused.append(f"priority {priority}: ignored without --sched fifo|rr")

    if cpu is not None:
        cpus = {cpu} if isinstance(cpu, int) else set(cpu)
        if not hasattr(os, "sched_setaffinity"):
            refused.append(f"cpu {sorted(cpus)}: os.sched_setaffinity not available on this platform")
        else:
            try:
                os.sched_setaffinity(0, cpus)
                applied.append(f"cpu affinity {','.join(map(str, sorted(cpus)))}")
            except (OSError, ValueError) as exc:
                refused.append(f"cpu affinity {sorted(cpus)}: {exc}")

    if timer_slack_ns is not None:
        if not linux:
            refused.append(f"timer slack {timer_slack_ns} ns: prctl is Linux only")
        else:
            try:
                rc = _c().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(int(timer_slack_ns)), 0, 0, 0)
                if rc == 0:
                    applied.append(f"timer slack {timer_slack_ns} ns")
                else:
                    refused.append(f"timer slack {timer_slack_ns} ns: prctl {_errno_text()}")
            except (OSError, AttributeError) as exc:
                refused.append(f"timer slack {timer_slack_ns} ns: {exc}")

    if lock_memory:
        if not linux:
            refused.append("mlockall: not attempted off Linux")
        else:
            try:
                libc = _c()
                # On-fault first: a touched page stays locked, but the mappings that are
                # never touched (library images, heap reservations) are not faulted in, so
                # the resident size stays that of the work (plain mlockall: +100 MB here).
                rc = libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)
                how = "current+future, on fault"
                if rc != 0 and ctypes.get_errno() == 22:       # EINVAL: a kernel without MCL_ONFAULT
                    rc = libc.mlockall(MCL_CURRENT | MCL_FUTURE)
                    how = "current+future"
                if rc == 0:
                    applied.append(f"mlockall {how}")
                else:
                    err = ctypes.get_errno()
                    hint = " (RLIMIT_MEMLOCK too small without root / CAP_IPC_LOCK)" if err in (1, 11, 12) else ""
                    refused.append(f"mlockall: {_errno_text()}{hint}")
            except (OSError, AttributeError) as exc:
                refused.append(f"mlockall: {exc}")

    if freeze_gc:
        if hasattr(gc, "freeze"):
            gc.collect()
            gc.freeze()
            applied.append(f"gc.freeze ({gc.get_freeze_count()} objects)")
        else:
            refused.append("gc.freeze: not available in this Python")
    return applied, refused
