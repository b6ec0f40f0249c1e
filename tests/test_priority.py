"""The tick thread's cooperative priority (edge.priority): I/O threads wait out its critical sections, keep
true arrival stamps, and never wait longer than the bound."""

from __future__ import annotations

import threading
import time

import numpy as np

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


def test_the_tick_loop_warms_with_the_tick_before_just_ahead_of_the_inputs() -> None:
    """Two real pod-sims at 200 Hz: before each tick, tick_loop has the pipeline warm the tick before, its
    pods resampled again (the same values), timed from the forecast of the inputs' arrival
    (PodManager.inputs_due_s): after the tick's time less the longest warm-up, and mostly over before the
    last pod sample of the tick came in. Before there is a pipeline to warm, nothing is warmed or counted."""
    from edge.pipeline import KeypointMailbox, PipelineSettings
    from edge.runner import TickLoopCounters, tick_loop

    class Warmed:  # stands in for Pipeline.warm: takes as long as a warm-up, notes what it was given
        def __init__(self) -> None:
            self.calls: list[tuple[float, float, float, dict]] = []  # (start, end, tick time, pods)

        def warm(self, t_tick_s, pods, keypoints=None, keypoints_arrived_s=None) -> None:
            t0 = time.monotonic()
            time.sleep(0.002)
            self.calls.append((t0, time.monotonic(), t_tick_s, pods))

    pods = [SimPod(f"535000000000009{i}", location, port=0).start()
            for i, location in enumerate((BodyLocation.PELVIS, BodyLocation.HEAD))]  # fmt: skip
    warmed, current = Warmed(), [None]
    handed = []
    try:
        with PodManager(ManagerSettings(urls=tuple(p.url for p in pods), scan_usb=False)) as manager:
            assert manager.wait_for_pods(2, timeout_s=5.0)
            time.sleep(0.3)
            counters = TickLoopCounters()
            times = [time.monotonic() + 0.1 + k / 60 for k in range(60)]
            loop = tick_loop(manager, KeypointMailbox(), times, PipelineSettings(), counters=counters,
                             warm=lambda: current[0])  # fmt: skip
            for tick in loop:
                handed.append(tick)
                if tick.index == 2:
                    current[0] = warmed  # a pipeline from here on
    finally:
        for pod in pods:
            pod.stop()
    by_time = {tick.t_s: tick for tick in handed}
    calls = warmed.calls
    assert counters.warmed == len(calls) >= 40 and 0 <= counters.warm_overran <= counters.warmed
    assert min(by_time[t_s].index for _, _, t_s, _ in calls) == 2  # the first warmed tick 3, with tick 2
    ahead = 0
    for start_s, end_s, t_s, warm_pods in calls:
        before = by_time[t_s]
        assert set(warm_pods) == set(before.pods)
        for location, sample in warm_pods.items():  # resampled again: the same values
            again, then = sample.resampled, before.pods[location].resampled
            np.testing.assert_array_equal(again.quat_world_from_sensor, then.quat_world_from_sensor)
            np.testing.assert_array_equal(again.acc_world_mps2, then.acc_world_mps2)
        nxt = next((tick for tick in handed if tick.index == before.index + 1), None)
        if nxt is None:
            continue
        # not before the tick's time less the longest warm-up (3 ms to start with) and the margin
        assert start_s >= nxt.t_s - 0.0035 - 0.001
        ahead += end_s <= max(s.arrived_s for s in nxt.pods.values())
    assert ahead >= 0.7 * len(calls)
