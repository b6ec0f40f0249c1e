"""How much of the CPUs the host left us: the steal time of a virtual machine, from /proc/stat (Linux).

A latency figure means little without it. On a shared VM the hypervisor runs other guests on our CPUs
("steal"): a tick it takes the CPU from waits off it. A busy host also leaves our caches cold, which shows as
the CPU time a tick's step takes (1.7-3 ms live against 1.1 ms back to back on this project's 2-core VM).
`sipose demo` and `sipose bench` report both beside the latency (`format_host`), and the latency measured
from the pod samples' own clocks (`format_pod_clock_latency`), which a host that delays the arrival stamps
cannot flatter:

    before = read_cpu_times()
    ...the session...
    steal_pct(before, read_cpu_times())          # {"all": %, "cpu0": %, ...}, or {} without /proc/stat
"""

from __future__ import annotations

from pathlib import Path

PROC_STAT = Path("/proc/stat")
# /proc/stat's cpu columns: user nice system idle iowait irq softirq steal (guest time is inside user)
_STEAL_COLUMN = 7
_N_COLUMNS = 8

CpuTimes = dict[str, tuple[int, int]]  # "all" / "cpuN" -> (total, steal) in clock ticks


def parse_cpu_times(proc_stat_text: str) -> CpuTimes:
    """The total and steal clock ticks of every "cpu" line of /proc/stat's text ("cpu" is "all")."""
    times: CpuTimes = {}
    for line in proc_stat_text.splitlines():
        fields = line.split()
        if not fields or not fields[0].startswith("cpu") or len(fields) < 1 + _N_COLUMNS:
            continue
        values = [int(v) for v in fields[1 : 1 + _N_COLUMNS]]
        times["all" if fields[0] == "cpu" else fields[0]] = (sum(values), values[_STEAL_COLUMN])
    return times


def read_cpu_times(path: Path = PROC_STAT) -> CpuTimes:
    """parse_cpu_times of /proc/stat now; {} where there is none (not Linux)."""
    try:
        return parse_cpu_times(path.read_text())
    except OSError:
        return {}


def steal_pct(before: CpuTimes, after: CpuTimes) -> dict[str, float]:
    """Per CPU (and "all"), the percentage of the time between the two readings that was stolen."""
    out = {}
    for name, (total_after, steal_after) in after.items():
        if name not in before:
            continue
        total_before, steal_before = before[name]
        elapsed = total_after - total_before
        if elapsed > 0:
            out[name] = 100.0 * (steal_after - steal_before) / elapsed
    return out


def format_host(host: dict | None) -> str:
    """The host's share of the latency: the CPU a step took, and the time the hypervisor stole."""
    if host is None:
        return "host: n/a"
    cpu = host["step_cpu_ms"]
    line = f"host: a step took p50 {cpu['p50']:.2f} ms, p99 {cpu['p99']:.2f} ms of CPU"
    if host["steal_pct"] is not None:
        line += f"; {host['steal_pct']:.1f} % of the CPUs' time stolen by the hypervisor"
        if host["steal_pct_tick_cpu"] is not None:
            line += f" ({host['steal_pct_tick_cpu']:.1f} % of the tick CPU's)"
    return line


def format_pod_clock_latency(from_pod_clocks: dict) -> str:
    """The latency measured from the pod samples' times on their fitted clocks (edge.demo), beside the one
    from their arrival stamps: the difference is the link's jitter and the stamps the host delayed."""
    return (
        f"latency from the samples' times on the pods' clocks: p50 {from_pod_clocks['p50']:.2f} ms, "
        f"p99 {from_pod_clocks['p99']:.2f} ms (with the link's jitter and late arrival stamps)"
    )
