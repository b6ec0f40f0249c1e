"""The pod simulator launcher (`edge.pods.simulator`) against the real `pod-sim` binary and transports.

Needs the simulator built (`cd firmware && cargo build --release -p pod-sim`, which .ci/run does before the
Python tests); without it these tests fail with SimulatorError saying so. The missing-binary error itself
is tested with SIPOSE_POD_SIM pointing nowhere.
"""

from __future__ import annotations

import csv
import socket
import time
from pathlib import Path

import pytest

from edge.pods.client import PodClient
from edge.pods.errors import PodDisconnected, PodError, ProtocolError
from edge.pods.protocol import BodyLocation, Hardware, SampleReport, decode_report
from edge.pods.simulator import (
    DEFAULT_LOCATIONS,
    SimPod,
    SimulatorError,
    default_serial,
    start_sim_pods,
)
from edge.pods.transport import PodTransport, open_pod


def read_samples(transport: PodTransport, duration_s: float) -> list[SampleReport | None]:
    """Every input report for `duration_s`: decoded, or None where it failed to decode (corrupted)."""
    out: list[SampleReport | None] = []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        raw = transport.read_report(0.1)
        if raw is None:
            continue
        try:
            report = decode_report(raw)
        except ProtocolError:
            out.append(None)
            continue
        assert isinstance(report, SampleReport)
        out.append(report)
    return out


def test_missing_binary_is_a_clear_error(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("SIPOSE_POD_SIM", str(tmp_path / "no-such-pod-sim"))
    with pytest.raises(SimulatorError, match="cargo build --release -p pod-sim"):
        SimPod().start()


def test_bad_options_are_refused_before_launch() -> None:
    with pytest.raises(SimulatorError, match="probability"):
        SimPod(drop_prob=1.5)
    with pytest.raises(SimulatorError, match="16 hexadecimal"):
        SimPod(serial="12")
    with pytest.raises(SimulatorError, match="body location"):
        SimPod(location="elbow")
    with pytest.raises(PodError):
        SimPod(motion="dance")


def test_default_serials_are_distinct_and_deterministic() -> None:
    serials = [default_serial(i) for i in range(12)]
    assert len(set(serials)) == 12
    assert serials[0] == "5350000000000001" and serials[11] == "535000000000000C"
    assert [default_serial(i) for i in range(12)] == serials


def test_six_pods_report_their_serials_and_the_six_body_sites() -> None:
    pods = start_sim_pods(6)
    try:
        assert len({pod.url for pod in pods}) == 6
        for i, pod in enumerate(pods):
            assert pod.url.startswith("sim://127.0.0.1:") and pod.port > 0
            with open_pod(pod.url) as transport:
                info = PodClient(transport).info()
                assert info.serial == default_serial(i) == pod.serial
                assert info.body_location == DEFAULT_LOCATIONS[i]
                assert info.hardware == Hardware.SIMULATOR
                samples = [s for s in read_samples(transport, 0.3) if s is not None]
                assert samples and all(s.body_location == DEFAULT_LOCATIONS[i] for s in samples)
    finally:
        for pod in pods:
            pod.stop()
    assert not any(pod.is_running() for pod in pods)


def test_kill_then_restart_comes_back_on_the_same_port_with_the_same_serial(tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    with SimPod("53500000000000AA", "head", truth_log=truth) as pod:
        url = pod.url
        transport = open_pod(url)
        before = [s for s in read_samples(transport, 0.5) if s is not None]
        assert len(before) > 50
        pod.kill()
        assert not pod.is_running()
        with pytest.raises(PodDisconnected):
            while True:
                transport.read_report(1.0)
        transport.close()
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", pod.port), timeout=1.0).close()

        pod.restart()
        assert pod.url == url
        with open_pod(url) as again:
            info = PodClient(again).info()
            assert info.serial == "53500000000000AA" and info.body_location == BodyLocation.HEAD
            after = [s for s in read_samples(again, 0.5) if s is not None]
        # A fresh boot: the pod clock and seq started over.
        assert after[0].t_pod_us < before[-1].t_pod_us or after[0].seq < before[-1].seq
    # The truth log spans both boots: seq runs from 0 twice.
    with truth.open() as f:
        seqs = [int(row["seq"]) for row in csv.DictReader(f)]
    assert seqs.count(0) == 2


def test_faults_reach_the_simulator(tmp_path: Path) -> None:
    (pod,) = start_sim_pods(1, truth_log_dir=tmp_path, drop_prob=0.2, corrupt_prob=0.1, seed=4)
    try:
        with open_pod(pod.url) as transport:
            got = read_samples(transport, 2.5)
    finally:
        pod.stop()
    good = [s for s in got if s is not None]
    corrupted = len(got) - len(good)
    generated = good[-1].seq - good[0].seq + 1
    lost = generated - len(got)
    # Binomial bounds, 4 sigma, for ~500 reports.
    sigma = (generated * 0.2 * 0.8) ** 0.5
    assert abs(lost - 0.2 * generated) < 4 * sigma, f"lost {lost} of {generated}"
    assert 0 < corrupted < 0.1 * len(got) + 4 * (len(got) * 0.09) ** 0.5
    # Link loss is not the pod's back-pressure: the pod's own drop counter (which counted the reports
    # generated before the host connected) does not move.
    assert len({s.dropped_count for s in good}) == 1
    truth = tmp_path / f"truth-{pod.serial}.csv"
    with truth.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= good[-1].seq + 1
    by_seq = {int(r["seq"]): int(r["t_pod_us"]) for r in rows}
    assert all(by_seq[s.seq] == s.t_pod_us for s in good)


def test_a_bad_flag_surfaces_the_simulators_own_message(tmp_path: Path) -> None:
    with pytest.raises(SimulatorError, match="raw sample file"):
        SimPod(motion=tmp_path).start()  # a folder, not a CSV: pod-sim refuses and says why
