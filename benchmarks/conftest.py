"""Benchmarks: ``pytest benchmarks --benchmark-enable``. The summary at the end lists
each figure (median, µs) and the ratios the timing document quotes."""

from __future__ import annotations

import pytest

_MEDIANS_US: dict[str, float] = {}


@pytest.fixture
def bench(benchmark, request):
    """``benchmark``, remembering its median under the test's id for the ratio table."""
    yield benchmark
    stats = getattr(benchmark, "stats", None)
    if stats is not None and getattr(stats, "stats", None) is not None:
        _MEDIANS_US[request.node.name.removeprefix("test_")] = stats.stats.median * 1e6


def pytest_terminal_summary(terminalreporter):
    if not _MEDIANS_US:
        return
    tr = terminalreporter
    tr.section("abs-hil figures (median, µs)")
    for name, value in sorted(_MEDIANS_US.items()):
        tr.write_line(f"  {name:<48} {value:12.2f}")
    ratios = []
    for name, value in sorted(_MEDIANS_US.items()):
        if "[cantools-" in name:
            fast = _MEDIANS_US.get(name.replace("[cantools-", "[fast-"))
            if fast:
                ratios.append((name.replace("[cantools-", "["), value / fast))
    if ratios:
        tr.section("cantools / generated fast codec (× slower)")
        for name, ratio in ratios:
            tr.write_line(f"  {name:<48} {ratio:8.1f}×")
    scipy_care = _MEDIANS_US.get("care[scipy]")
    ham_care = _MEDIANS_US.get("care[hamiltonian]")
    if scipy_care and ham_care:
        tr.section("LQR CARE: scipy / Hamiltonian (× slower)")
        tr.write_line(f"  {'care':<48} {scipy_care / ham_care:8.1f}×")
