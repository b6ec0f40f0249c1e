"""edge.host: the steal time of the CPUs from /proc/stat."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from edge.host import format_host, format_pod_clock_latency, parse_cpu_times, read_cpu_times, steal_pct

# Two readings of a 2-CPU guest's /proc/stat, 1 s apart (100 ticks per CPU): cpu1 lost 10 ticks to the host.
BEFORE = """cpu  2000 70 350 3400 17 0 26 40 0 0
cpu0 1000 35 175 1700 8 0 13 20 0 0
cpu1 1000 35 175 1700 9 0 13 20 0 0
intr 12345 0 0
ctxt 999
"""
AFTER = """cpu  2090 70 360 3490 17 0 26 50 0 0
cpu0 1040 35 180 1755 8 0 13 20 0 0
cpu1 1050 35 180 1735 9 0 13 30 0 0
intr 12399 0 0
"""


def test_steal_is_the_share_of_each_cpus_elapsed_ticks() -> None:
    before, after = parse_cpu_times(BEFORE), parse_cpu_times(AFTER)
    assert set(before) == {"all", "cpu0", "cpu1"}
    assert before["cpu1"] == (1000 + 35 + 175 + 1700 + 9 + 0 + 13 + 20, 20)  # guest columns not counted
    got = steal_pct(before, after)
    assert got["cpu0"] == pytest.approx(0.0)
    assert got["cpu1"] == pytest.approx(100.0 * 10 / 100)
    assert got["all"] == pytest.approx(100.0 * 10 / 200)


def test_no_proc_stat_means_no_figures(tmp_path: Path) -> None:
    assert read_cpu_times(tmp_path / "missing") == {}
    assert steal_pct({}, parse_cpu_times(AFTER)) == {}
    assert parse_cpu_times("cpu 1 2\nnot a cpu line\n") == {}  # too few columns: not counted


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/stat is Linux's")
def test_this_machine_reads() -> None:
    first = read_cpu_times()
    assert "all" in first and all(steal <= total for total, steal in first.values())
    cpus = os.cpu_count() or 1
    assert len(first) >= 2 and len(first) <= cpus + 1
    os.sched_yield()
    assert all(0.0 <= v <= 100.0 for v in steal_pct(first, read_cpu_times()).values())


def test_the_summary_line_says_what_it_has() -> None:
    cpu = {"p50": 2.95, "p99": 3.87}
    full = format_host({"step_cpu_ms": cpu, "steal_pct": 1.94, "steal_pct_tick_cpu": 2.2})
    assert full == (
        "host: a step took p50 2.95 ms, p99 3.87 ms of CPU; 1.9 % of the CPUs' time stolen by the hypervisor "
        "(2.2 % of the tick CPU's)"
    )
    no_proc = format_host({"step_cpu_ms": cpu, "steal_pct": None, "steal_pct_tick_cpu": None})
    assert no_proc == "host: a step took p50 2.95 ms, p99 3.87 ms of CPU"
    assert format_host(None) == "host: n/a"
    assert format_pod_clock_latency({"p50": 2.666, "p99": 4.131}) == (
        "latency from the samples' times on the pods' clocks: p50 2.67 ms, p99 4.13 ms "
        "(with the link's jitter and late arrival stamps)"
    )
