"""The tick thread's cooperative priority (edge.priority): I/O threads wait out its critical sections, keep
true arrival stamps, and never wait longer than the bound."""

from __future__ import annotations

import threading
import time

from edge.pods.manager import ManagerSettings, PodManager
from edge.pods.protocol import BodyLocation
from edge.pods.simulator import SimPod
from edge.priority import TICK_PRIORITY, TickPriority


def test_wait_returns_at_once_outside_and_after_the_section_inside() -> None:
    gate = TickPriority(max_wait_s=5.0)
    t0 = time.monotonic()
    gate.wait()
    assert time.monotonic() - t0 < 0.01 and gate.deferred == 0
    woke: list[float] = []
    with gate.critical():
        assert gate.in_critical
        waiter = threading.Thread(target=lambda: (gate.wait(), woke.append(time.monotonic())))
        waiter.start()
        time.sleep(0.1)
        assert not woke  # still waiting while the section runs
        t_end = time.monotonic()
    waiter.join(2.0)
    assert woke and woke[0] >= t_end and woke[0] - t_end < 0.05 and gate.deferred == 1
    # a section that never ends holds an I/O thread for at most max_wait_s
    stuck = TickPriority(max_wait_s=0.05)
    with stuck.critical():
        t0 = time.monotonic()
        stuck.wait()
        assert 0.04 < time.monotonic() - t0 < 0.5


def test_pod_samples_wait_out_a_tick_and_the_first_keeps_its_arrival_time() -> None:
    """A real pod-sim at 200 Hz: during a critical section the manager buffers nothing new; right after
    it, the report that arrived first during it is in, stamped when it arrived (inside the section), and
    none is missing."""
    gate_bound_s = TICK_PRIORITY.max_wait_s
    with SimPod("5350000000000077", BodyLocation.HEAD, port=0).start() as sim:
        with PodManager(ManagerSettings(urls=(sim.url,), scan_usb=False)) as manager:
            assert manager.wait_for_pods(1, timeout_s=5.0)
            time.sleep(0.5)
            serial = manager.serials()[0]
            with TICK_PRIORITY.critical():
                t_start = time.monotonic()
                before = manager.history(serial).t_host_s.size
                time.sleep(0.03)  # six reports' time, within the gate's bound
                during = manager.history(serial).t_host_s.size
                t_end = time.monotonic()
            time.sleep(0.1)
            history = manager.history(serial)
            stats = manager.stats()[serial]
    assert 0.03 < gate_bound_s
    assert during - before <= 1  # at most a report already past the gate when it closed
    stamped_inside = history.t_receive_s[(history.t_receive_s > t_start) & (history.t_receive_s < t_end)]
    assert 1 <= stamped_inside.size <= 2
    assert history.t_receive_s[-1] > t_end  # the stream goes on after the section
    assert stats.missing_samples == 0


def test_after_a_stall_the_tick_loop_resumes_on_a_live_tick() -> None:
    """A consumer that spends 300 ms on one tick (the calibration's fit): the ticks that fell due meanwhile
    are dropped and counted, and the next one handed out is live (its deadline not passed), not a backlog."""
    from edge.pipeline import KeypointMailbox, PipelineSettings
    from edge.runner import DEFAULT_LAG_S, TickLoopCounters, tick_loop

    with SimPod("5350000000000078", BodyLocation.PELVIS, port=0).start() as sim:
        with PodManager(ManagerSettings(urls=(sim.url,), scan_usb=False)) as manager:
            assert manager.wait_for_pods(1, timeout_s=5.0)
            t0 = time.monotonic() + 0.3
            counters = TickLoopCounters()
            times = [t0 + k / 60 for k in range(60)]
            handed: list[tuple[int, float]] = []
            for tick in tick_loop(manager, KeypointMailbox(), times, PipelineSettings(), counters=counters):
                handed.append((tick.index, time.monotonic()))
                if tick.index == 5:
                    time.sleep(0.3)  # 18 ticks' time
    indices = [i for i, _ in handed]
    after = indices[indices.index(5) + 1]
    assert after >= 5 + 17 and counters.skipped == after - 6
    t_after = dict(handed)[after]
    assert t_after <= times[after] + DEFAULT_LAG_S + 0.005  # live: its deadline not passed, not a backlog
    assert counters.ticks + counters.skipped == 60
