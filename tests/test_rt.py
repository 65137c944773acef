"""abs_common.rt: every setting is applied or reported as refused, never raised.

Each case runs in a fresh interpreter, so mlockall, gc.freeze and a scheduling
class never leak into the test process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(body: str) -> dict:
    code = textwrap.dedent(body) + textwrap.dedent("""
        import json as _json
        print(_json.dumps({"applied": applied, "refused": refused, **globals().get("extra", {})}))
    """)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_defaults_apply_the_unprivileged_settings():
    result = _run("""
        from abs_common.rt import apply_realtime, timer_slack_ns
        applied, refused = apply_realtime()
        extra = {"slack": timer_slack_ns()}
    """)
    assert any(s.startswith("timer slack 1 ns") for s in result["applied"])
    assert result["slack"] == 1
    assert any(s.startswith("gc.freeze") for s in result["applied"])
    # mlockall is either applied or reported, never silently dropped.
    assert any("mlockall" in s for s in result["applied"] + result["refused"])
    assert not any(s.startswith("sched") for s in result["applied"] + result["refused"])


def test_unknown_policy_and_priority_without_policy_are_refused():
    result = _run("""
        from abs_common.rt import apply_realtime
        a1, r1 = apply_realtime(sched="deadline", timer_slack_ns=None, lock_memory=False, freeze_gc=False)
        a2, r2 = apply_realtime(priority=10, timer_slack_ns=None, lock_memory=False, freeze_gc=False)
        applied, refused = a1 + a2, r1 + r2
    """)
    assert result["applied"] == []
    assert any("unknown policy" in s for s in result["refused"])
    assert any(s.startswith("priority 10") for s in result["refused"])


def test_affinity_to_a_cpu_that_does_not_exist_is_refused():
    result = _run("""
        from abs_common.rt import apply_realtime
        applied, refused = apply_realtime(cpu=4096, timer_slack_ns=None, lock_memory=False, freeze_gc=False)
    """)
    assert any(s.startswith("cpu affinity") for s in result["refused"])


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no sched_setscheduler here")
def test_fifo_without_privilege_is_reported_refused():
    # Import first: the unprivileged user may not read this interpreter's library.
    drop = ("import os, json\nfrom abs_common.rt import apply_realtime\n"
            "if os.geteuid() == 0:\n    os.setgid(65534); os.setuid(65534)\n")
    if os.geteuid() != 0 and os.getenv("ABS_HIL_HAS_RTPRIO"):
        pytest.skip("this user may have an RLIMIT_RTPRIO that allows SCHED_FIFO")
    result = _run(drop + """
applied, refused = apply_realtime(sched="fifo", priority=10, lock_memory=True)
""")
    assert any(s.startswith("sched fifo") and "not permitted" in s for s in result["refused"]), result
    assert not any(s.startswith("sched fifo") for s in result["applied"])
    assert any(s.startswith("timer slack") for s in result["applied"])     # no privilege needed


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="needs root")
def test_fifo_as_root_is_applied():
    result = _run("""
        import os
        from abs_common.rt import apply_realtime
        applied, refused = apply_realtime(sched="fifo", priority=10, cpu=0, lock_memory=False, freeze_gc=False)
        extra = {"policy": os.sched_getscheduler(0), "fifo": os.SCHED_FIFO, "cpus": sorted(os.sched_getaffinity(0))}
    """)
    assert "sched fifo priority 10" in result["applied"]
    assert result["policy"] == result["fifo"]
    assert result["cpus"] == [0]
