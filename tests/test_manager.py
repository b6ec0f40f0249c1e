"""The pod manager over real sockets: sequence accounting with a scripted pod peer, the locations file,
and the issue's acceptance runs against real pod-sim processes (edge.pods.simulator).

The scripted peer is a TCP server speaking the serial framing byte for byte (edge.pods.framing +
edge.pods.protocol encoders), so the manager runs its real transport, client, decoder and threads; it
lets a test send exactly the sequence an edge case needs (late, duplicate, rebooted, corrupted reports).
"""

from __future__ import annotations

import dataclasses
import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from podkit import PodPeer, make_info, make_sample

from edge.pods.locations import LocationsError, PodLocations
from edge.pods.manager import ManagerSettings, PodHistory, PodManager, PodStats
from edge.pods.protocol import BodyLocation
from edge.pods.simulator import SimPod, read_truth_log

SERIAL = "5350AA0000000042"
PERIOD_US = 5000


def sample_report(seq: int, t_pod_us: int, dropped_count: int = 0, angle_rad: float = 0.0) -> bytes:
    """A HEAD pod's sample turned `angle_rad` about z; acc x carries the seq, to check interpolation."""
    return make_sample(
        seq=seq,
        t_pod_us=t_pod_us,
        quat_world_from_sensor=(float(np.cos(angle_rad / 2)), 0.0, 0.0, float(np.sin(angle_rad / 2))),
        acc_world_mps2=(float(seq), 0.0, 0.0),
        dropped_count=dropped_count,
        body_location=BodyLocation.HEAD,
    ).encode()


class ScriptedPod:
    """A TCP server that, per connection, runs a `PodPeer` sending one script of input reports at 200 Hz."""

    def __init__(self, scripts: list[list[bytes]]) -> None:
        self.scripts = scripts
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.done = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"sim://127.0.0.1:{self.port}"

    def _serve(self) -> None:
        info = make_info(serial=SERIAL, body_location=BodyLocation.HEAD)
        for script in self.scripts:
            conn, _ = self.server.accept()
            # The pause lets the host read INFO first, as a pod's stream starts with the link.
            peer = PodPeer(conn.fileno(), info=info, script=script, script_delay_s=0.2)
            peer.script_done.wait()
            time.sleep(0.2)
            peer.stop()
            conn.close()
        self.done.set()

    def close(self) -> None:
        self.server.close()


@pytest.fixture
def no_usb_settings() -> Iterator[ManagerSettings]:
    yield ManagerSettings(scan_usb=False, retry_interval_s=0.05)


def run_scripts(scripts: list[list[bytes]], settings: ManagerSettings) -> PodManager:
    peer = ScriptedPod(scripts)
    manager = PodManager(dataclasses.replace(settings, urls=(peer.url,)))
    manager.start()
    try:
        assert peer.done.wait(30.0), "the scripted pod did not finish"
        time.sleep(0.3)
    finally:
        manager.stop()
        peer.close()
    return manager


def test_seq_gaps_pod_drops_late_and_duplicates_are_counted(no_usb_settings: ManagerSettings) -> None:
    # Sent order: 120 and 121 lost on the link; 171..175 dropped by the pod itself (its dropped_count
    # goes 0 -> 5 across the hole); 150 arrives late, after 152; 130 twice in a row; 155 again after 163.
    order = [s for s in range(100, 200) if s not in (120, 121, 150) and not 171 <= s <= 175]
    order.insert(order.index(152) + 1, 150)
    order.insert(order.index(130) + 1, 130)
    order.insert(order.index(163) + 1, 155)
    reports = [sample_report(s, s * PERIOD_US, dropped_count=5 if s > 170 else 0) for s in order]
    manager = run_scripts([reports], no_usb_settings)
    stats = manager.stats()[SERIAL]
    assert stats.samples == 100 - 2 - 5 - 1
    assert stats.late == 1
    assert stats.missing_samples == 2 + 5
    assert stats.pod_dropped == 5
    assert stats.link_lost == 2
    assert stats.duplicates == 2
    assert stats.received == len(order)
    assert stats.reboots == 0
    history = manager.history(SERIAL)
    assert history.seq.tolist() == [
        s for s in range(100, 200) if s not in (120, 121, 150) and not 171 <= s <= 175
    ]


def test_corrupted_and_broken_frames_are_counted_by_reason(no_usb_settings: ManagerSettings) -> None:
    reports = [sample_report(s, s * PERIOD_US) for s in range(50)]
    bad_crc = bytearray(reports[10])
    bad_crc[20] ^= 0x40
    reports[10] = bytes(bad_crc)
    reports[20] = b"\x05\x01\x02\x03\x00"  # a frame whose COBS says 5 bytes but holds 3: broken framing
    manager = run_scripts([reports], no_usb_settings)
    stats = manager.stats()[SERIAL]
    assert stats.bad_by_reason == {"crc": 1}
    assert stats.bad_frames == 1
    assert stats.samples == 48
    assert stats.missing_samples == 2  # seq 10 (bad crc) and 20 (lost in framing)


def test_reattach_keeps_counting_and_a_reboot_is_detected(no_usb_settings: ManagerSettings) -> None:
    first = [sample_report(s, 1_000_000 + s * PERIOD_US) for s in range(0, 100)]
    # Same pod, link back without a reboot: seq and clock continue, 40 samples missed meanwhile.
    second = [sample_report(s, 1_000_000 + s * PERIOD_US) for s in range(140, 240)]
    # Then the pod reboots: seq and clock start over.
    third = [sample_report(s, 10_000 + s * PERIOD_US) for s in range(0, 200)]
    manager = run_scripts([first, second, third], no_usb_settings)
    stats = manager.stats()[SERIAL]
    assert stats.reconnects == 2
    assert stats.missing_samples == 40
    assert stats.reboots == 1
    assert stats.samples == 400
    assert stats.outage_s > 0.2
    # The reboot gap is estimated from host time (the peer paused about 0.6 s: ~120 samples).
    assert 60 <= stats.reboot_missing_samples_est <= 300
    assert stats.location is BodyLocation.HEAD  # as the pod reports it, pods.json being empty


def test_samples_at_uses_locations_and_flags_gaps(no_usb_settings: ManagerSettings, tmp_path: Path) -> None:
    reports = [sample_report(s, s * PERIOD_US, angle_rad=s * 0.01) for s in range(200)]
    peer = ScriptedPod([reports])
    locations = PodLocations({SERIAL: BodyLocation.PELVIS}, path=tmp_path / "pods.json")
    settings = dataclasses.replace(no_usb_settings, urls=(peer.url,))
    with PodManager(settings, locations) as manager:
        assert peer.done.wait(30.0)
        history = manager.history(SERIAL)
        t_query_s = np.concatenate([history.t_host_s[[10, 50]] + 0.0025, [history.t_host_s[-1] + 1.0]])
        frame = manager.samples_at(t_query_s)
    peer.close()
    assert set(frame) == {BodyLocation.PELVIS}
    out = frame[BodyLocation.PELVIS]
    assert out.valid.tolist() == [True, True, False]
    # Half way between seq 10 and 11 (acc x carries the seq).
    np.testing.assert_allclose(out.acc_world_mps2[:2, 0], [10.5, 50.5], atol=0.05)
    yaw_rad = 2 * np.arctan2(out.quat_world_from_sensor[:2, 3], out.quat_world_from_sensor[:2, 0])
    np.testing.assert_allclose(yaw_rad, [0.105, 0.505], atol=1e-3)


# --- locations file -----------------------------------------------------------------------------------


def test_locations_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "state" / "pods.json"
    locations = PodLocations(path=path)
    assert locations.assign("e6614103e7452d2f", BodyLocation.PELVIS) is None
    locations.assign("E6614103E7452D30", BodyLocation.HEAD)
    # Moving a location to another pod unassigns the first.
    assert locations.assign("E6614103E7452D31", BodyLocation.HEAD) == "E6614103E7452D30"
    locations.save()
    assert json.loads(path.read_text()) == {
        "version": 1,
        "pods": {"E6614103E7452D2F": "pelvis", "E6614103E7452D31": "head"},
    }
    loaded = PodLocations.load(path)
    assert loaded.items() == locations.items()
    assert loaded.location_of("E6614103E7452D2F") is BodyLocation.PELVIS


@pytest.mark.parametrize(
    ("document", "named"),
    [
        ({"version": 1, "pods": {"E6614103E7452D2F": "elbow"}}, "'elbow'"),
        ({"version": 1, "pods": {"XYZ": "head"}}, "'XYZ'"),
        ({"version": 2, "pods": {}}, "version 2"),
        ({"version": 1, "pods": {}, "extra": 1}, "'extra'"),
        (
            {"version": 1, "pods": {"E6614103E7452D2F": "head", "E6614103E7452D30": "head"}},
            "E6614103E7452D30",
        ),
        ({"version": 1, "pods": {"E6614103E7452D2F": 3}}, "3"),
    ],
)
def test_locations_file_errors_name_the_bad_value(tmp_path: Path, document: object, named: str) -> None:
    path = tmp_path / "pods.json"
    path.write_text(json.dumps(document))
    with pytest.raises(LocationsError, match=named.replace("(", r"\(")) as info:
        PodLocations.load(path)
    assert str(path) in str(info.value)


def test_missing_locations_file_is_empty_and_garbage_is_an_error(tmp_path: Path) -> None:
    assert len(PodLocations.load(tmp_path / "absent.json")) == 0
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(LocationsError, match="bad.json"):
        PodLocations.load(tmp_path / "bad.json")


# --- acceptance: real pod-sim processes ----------------------------------------------------------------


def launch_sim(
    tmp_path: Path, index: int, extra: dict[str, object], truth_name: str, port: int = 0
) -> SimPod:
    """A real pod-sim process with a truth log; serial and location by `index`."""
    return SimPod(
        f"53500000000000{index + 0xA0:02X}",
        list(BodyLocation)[1 + index % 6],
        port=port,
        truth_log=tmp_path / truth_name,
        **extra,  # type: ignore[arg-type]
    ).start()


RUN_S = 10.0
WARM_UP_S = 2.0
CLOCK_TOLERANCE_S = 1e-3


def clock_errors_s(
    history_seq: np.ndarray, history_t_host_s: np.ndarray, truth: dict[int, int]
) -> np.ndarray:
    """Fitted host time minus true sample time, for every buffered sample after the warm-up."""
    seqs = history_seq.tolist()
    t_true_s = np.array([truth[s] * 1e-9 for s in seqs])
    warm = t_true_s >= t_true_s[0] + WARM_UP_S
    return (history_t_host_s - t_true_s)[warm]


def truth_span(truth: dict[int, int], first_seq: int, last_seq: int) -> set[int]:
    return {s for s in truth if first_seq <= s <= last_seq}


def test_six_pods_ten_seconds_clock_fit_and_a_killed_pod(tmp_path: Path) -> None:
    sims = [
        launch_sim(tmp_path, i, {"clock_ppm": 100.0, "jitter_us": 500.0}, truth_name=f"truth{i}.csv")
        for i in range(6)
    ]
    settings = ManagerSettings(urls=tuple(s.url for s in sims), scan_usb=False, retry_interval_s=0.05)
    killed = sims[2]
    try:
        with PodManager(settings) as manager:
            assert manager.wait_for_pods(6, timeout_s=10.0), manager.stats()
            time.sleep(RUN_S / 2)
            killed.kill()
            time.sleep(0.5)
            restarted = launch_sim(
                tmp_path,
                2,
                {"clock_ppm": 100.0, "jitter_us": 500.0},
                truth_name="truth2-restarted.csv",
                port=killed.port,
            )
            sims.append(restarted)
            time.sleep(RUN_S / 2)
            stats = manager.stats()
            histories = {s.serial: manager.history(s.serial) for s in sims}
    finally:
        for sim in sims:
            sim.stop()

    report = []
    for i, sim in enumerate(sims[:6]):
        st = stats[sim.serial]
        history = histories[sim.serial]
        if sim is killed:
            continue
        truth = read_truth_log(sim.truth_log)
        expected = truth_span(truth, int(history.seq[0]), int(history.seq[-1]))
        got = set(history.seq.tolist())
        arrived = len(got & expected) / len(expected)
        errors = np.abs(clock_errors_s(history.seq, history.t_host_s, truth))
        report.append((i, len(expected), arrived, errors.max() * 1e3, np.percentile(errors, 99) * 1e3))
        assert len(expected) >= 0.95 * RUN_S * 200, f"pod {i}: only {len(expected)} samples generated"
        assert arrived >= 0.999, f"pod {i}: {arrived:.4%} arrived"
        # The other five lose nothing while one pod is killed and restarted.
        assert got == expected and st.missing_samples == 0 and st.reconnects == 0, (i, st)
        assert errors.max() < CLOCK_TOLERANCE_S, f"pod {i}: clock error {errors.max() * 1e3:.3f} ms"

    # The killed pod: re-attached, its reboot seen, its gap counted.
    st = stats[killed.serial]
    assert st.reconnects == 1 and st.reboots == 1, st
    truth_a, truth_b = read_truth_log(killed.truth_log), read_truth_log(restarted.truth_log)
    history = histories[killed.serial]
    restart_at = int(np.flatnonzero(np.diff(history.seq) < 0)[0]) + 1
    seq_a, seq_b = history.seq[:restart_at], history.seq[restart_at:]
    # Before the kill nothing was lost; after the restart nothing either.
    assert set(seq_a.tolist()) == truth_span(truth_a, int(seq_a[0]), int(seq_a[-1]))
    assert set(seq_b.tolist()) == truth_span(truth_b, int(seq_b[0]), int(seq_b[-1]))
    assert st.missing_samples == 0
    # The gap: sample slots between the last sample before the kill and the first after the restart.
    true_gap_s = (truth_b[int(seq_b[0])] - truth_a[int(seq_a[-1])]) * 1e-9
    true_gap_samples = round(true_gap_s * 200) - 1
    assert abs(st.reboot_missing_samples_est - true_gap_samples) <= 1, (st, true_gap_samples)
    assert st.outage_s == pytest.approx(true_gap_s, abs=CLOCK_TOLERANCE_S * 2)
    for part, seqs, t_host_s, truth in (
        ("before the kill", seq_a, history.t_host_s[:restart_at], truth_a),
        ("after the restart", seq_b, history.t_host_s[restart_at:], truth_b),
    ):
        errors = np.abs(clock_errors_s(seqs, t_host_s, truth))
        report.append((2, len(seqs), 1.0, errors.max() * 1e3, np.percentile(errors, 99) * 1e3))
        assert errors.max() < CLOCK_TOLERANCE_S, f"killed pod {part}: {errors.max() * 1e3:.3f} ms"
    for i, generated, arrived, max_ms, p99_ms in report:
        print(
            f"pod {i}: {generated} generated, {arrived:.4%} arrived, "
            f"clock error max {max_ms:.3f} ms p99 {p99_ms:.3f} ms"
        )
    print(
        f"killed pod: gap {true_gap_s * 1e3:.1f} ms = {true_gap_samples} samples, "
        f"counted {st.reboot_missing_samples_est}"
    )


def run_one_sim(
    tmp_path: Path, faults: dict[str, object], settings: ManagerSettings | None = None
) -> tuple[PodStats, PodHistory, dict[int, int], set[int]]:
    """One pod-sim with `faults` under a manager for 5 s: its stats, the buffered seqs, the truth log,
    and the seqs the pod generated across the buffered span."""
    sim = launch_sim(tmp_path, 0, faults, truth_name="truth.csv")
    settings = dataclasses.replace(settings or ManagerSettings(scan_usb=False), urls=(sim.url,))
    try:
        with PodManager(settings) as manager:
            assert manager.wait_for_pods(1, timeout_s=10.0)
            time.sleep(5.0)
            st = manager.stats()[sim.serial]
            history = manager.history(sim.serial)
    finally:
        sim.stop()
    truth = read_truth_log(sim.truth_log)
    expected = truth_span(truth, int(history.seq[0]), int(history.seq[-1]))
    return st, history, truth, expected


@pytest.mark.parametrize(
    ("faults", "kind"),
    [
        ({"drop_prob": 0.03}, "lost"),
        ({"corrupt_prob": 0.03}, "corrupted"),
        ({"delay_prob": 0.02, "jitter_us": 500.0, "clock_ppm": -80.0}, "delayed"),
    ],
)
def test_fault_injection_is_counted_exactly(tmp_path: Path, faults: dict[str, object], kind: str) -> None:
    st, history, truth, expected = run_one_sim(tmp_path, faults)
    got = set(history.seq.tolist())
    assert got <= expected
    absent = len(expected - got)
    assert st.missing_samples == absent
    assert st.pod_dropped == 0 and st.duplicates == 0 and st.late == 0
    if kind == "lost":
        assert absent > 0 and st.bad_by_reason == {}
    elif kind == "corrupted":
        # Every absent report arrived corrupted and was counted; at most one more at each end of the span.
        assert absent > 0 and absent <= st.bad_by_reason.get("crc", 0) <= absent + 2, st
        assert set(st.bad_by_reason) == {"crc"}
    else:
        assert absent == 0
        errors = np.abs(clock_errors_s(history.seq, history.t_host_s, truth))
        assert errors.max() < CLOCK_TOLERANCE_S


def test_link_drop_is_reattached_and_its_gap_counted_exactly(tmp_path: Path) -> None:
    # The manager waits a while before reopening, so the pod really misses samples meanwhile.
    settings = ManagerSettings(scan_usb=False, retry_interval_s=0.3)
    st, history, _, expected = run_one_sim(tmp_path, {"disconnect_after_s": 2.0}, settings)
    absent = len(expected - set(history.seq.tolist()))
    assert st.reconnects == 1 and st.reboots == 0, st
    assert absent > 0.2 * 200  # at least the retry interval's worth
    assert st.missing_samples == absent
    # With no host the pod drops its reports itself, and counts them: dropped_count tells us.
    assert st.pod_dropped == absent
    assert st.outage_s > 0.2


def test_tick_waits_for_the_samples_after_it_and_reports_their_arrival(tmp_path: Path) -> None:
    sims = [SimPod(f"53500000000000{i:02X}", location, port=0).start()
            for i, location in enumerate((BodyLocation.PELVIS, BodyLocation.HEAD), start=1)]  # fmt: skip
    try:
        settings = ManagerSettings(urls=tuple(s.url for s in sims), scan_usb=False)
        seen: list[tuple[str, BodyLocation, int, float]] = []
        with PodManager(settings, PodLocations(path=tmp_path / "pods.json")) as manager:
            # the recorder's hook: every accepted sample with its fitted host time
            manager.on_sample = lambda serial, loc, report, t_s: seen.append((serial, loc, report.seq, t_s))
            assert manager.wait_for_pods(2, timeout_s=5.0)
            time.sleep(1.0)  # the clock fits settle
            t_tick_s = time.monotonic()
            assert manager.wait_for_samples_after(t_tick_s, deadline_s=t_tick_s + 0.1)
            waited_s = time.monotonic() - t_tick_s
            assert waited_s < 0.05  # a 200 Hz pod's next sample comes within 5 ms plus link delay
            ticks = manager.tick(t_tick_s)
            assert set(ticks) == {BodyLocation.PELVIS, BodyLocation.HEAD}
            for tick in ticks.values():
                assert bool(tick.resampled.valid[0])
                assert tick.arrived_s is not None and t_tick_s <= tick.arrived_s <= time.monotonic()
                # that sample's fitted time: at or after the tick, and no later than its arrival (the fit
                # is the quickest transport seen)
                assert tick.t_sample_s is not None and t_tick_s <= tick.t_sample_s <= tick.arrived_s + 0.001
            for serial in manager.serials():  # ...the very sample that arrived then
                history, tick = manager.history(serial), ticks[manager.location_of(serial)]
                k = int(np.searchsorted(history.t_host_s, t_tick_s))
                assert (history.t_host_s[k], history.t_receive_s[k]) == (tick.t_sample_s, tick.arrived_s)
            # a tick a second in the future: nothing after it yet, the wait gives up at its deadline
            start_s = time.monotonic()
            assert not manager.wait_for_samples_after(start_s + 1.0, deadline_s=start_s + 0.05)
            assert 0.04 < time.monotonic() - start_s < 0.5
            assert all(t.arrived_s is t.t_sample_s is None for t in manager.tick(start_s + 1.0).values())
            stats = manager.stats()
        assert {loc for _, loc, _, _ in seen} == {BodyLocation.PELVIS, BodyLocation.HEAD}
        for serial in stats:
            mine = [(seq, t_s) for s_, _, seq, t_s in seen if s_ == serial]
            assert len(mine) >= stats[serial].samples - 2  # every accepted sample (a reader may be mid-call)
            assert all(b[0] == a[0] + 1 for a, b in zip(mine, mine[1:], strict=False))
    finally:
        for sim in sims:
            sim.stop()


def test_tick_bracket_matches_resample_on_the_recent_history() -> None:
    """PodManager.tick's fast path (ring.bracket + one interpolate for all pods) gives what `resample` gives
    on the same recent history: inside, exact hits, before / after the window, across a gap, with the
    ring wrapped, and (by taking the general path) after a clock refit put a time backwards."""
    from edge.pods.manager import _Ring
    from edge.pods.resample import interpolate, resample

    rng = np.random.default_rng(7)
    ring = _Ring(capacity=64)
    t_s, times = 100.0, []
    for k in range(150):  # wraps the ring twice
        t_s += 0.2 if k == 120 else 0.005 + rng.uniform(-1e-4, 1e-4)  # one 200 ms gap
        if k == 140:
            t_s -= 0.012  # a refit puts one sample before its predecessor
        q = rng.normal(size=4)
        acc, gyr = tuple(rng.normal(size=3)), tuple(rng.normal(size=3))
        sample = make_sample(seq=k, quat_world_from_sensor=tuple(q / np.linalg.norm(q)), acc_world_mps2=acc,
                             gyr_sensor_rps=gyr)  # fmt: skip
        ring.push(sample, t_s, t_s + 0.001)
        times.append(t_s)
        if k < 20:
            continue
        last_n = 22
        history = ring.history(last_n)
        for t_query in (*rng.uniform(history.t_host_s[0] - 0.02, t_s + 0.01, 8), history.t_host_s[0], t_s):
            want = resample(history.series, np.array([t_query]), 0.05)
            after = np.searchsorted(history.t_host_s, t_query, side="left")
            want_arrived = float(history.t_receive_s[after]) if after < history.t_host_s.size else None
            found = ring.bracket(float(t_query), last_n)
            if found is None:  # the general path: only right after the time went backwards
                assert 140 <= k < 140 + last_n
                continue
            pair, first = found
            assert (None if first is None else first[0]) == want_arrived
            if first is not None:  # with that sample's fitted time
                assert first[1] == history.t_host_s[after]
            ok = pair is not None and pair[1][0] - pair[0][0] <= 0.05
            assert ok == bool(want.valid[0]), (k, t_query)
            if ok:
                (t0, q0, a0, g0), (t1, q1, a1, g1) = pair
                quat, acc, gyr = interpolate(np.array([t0]), np.array([t1]), q0[None], q1[None], a0[None],
                                             a1[None], g0[None], g1[None], np.array([t_query]))  # fmt: skip
                np.testing.assert_allclose(quat, want.quat_world_from_sensor, atol=1e-12)
                np.testing.assert_allclose(acc, want.acc_world_mps2, atol=1e-12)
                np.testing.assert_allclose(gyr, want.gyr_sensor_rps, atol=1e-12)
