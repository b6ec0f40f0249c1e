"""The serial transport and PodClient against the real pod simulator binary (`pod-sim`, built from pod-core).

Needs the simulator built (`cd firmware && cargo build --release -p pod-sim`, which .ci/run does before the
Python tests); without it the tests fail and say so.
"""

from __future__ import annotations

import itertools
import subprocess
import time
from collections.abc import Iterator

import pytest
from podkit import pod_sim_binary_or_fail

from edge.pods.client import PodClient
from edge.pods.errors import CommandFailed, PodDisconnected
from edge.pods.protocol import (
    BodyLocation,
    Command,
    CommandStatus,
    Hardware,
    ReportCounters,
    SampleReport,
    args_set_body_location,
)
from edge.pods.transport import open_pod
from edge.pods.transport_serial import SerialPodTransport

SIM_SERIAL = "5350000000000ABC"
REPORT_RATE_HZ = 200


def start_sim(*extra: str) -> tuple[subprocess.Popen[str], str]:
    binary = pod_sim_binary_or_fail()
    proc = subprocess.Popen(
        [str(binary), "--port", "0", "--serial", SIM_SERIAL, "--location", "pelvis", "--seed", "7", *extra],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    first = proc.stdout.readline().split()
    assert first[:1] == ["LISTENING"], f"pod-sim said {first!r}"
    return proc, f"sim://127.0.0.1:{int(first[1])}"


@pytest.fixture
def sim() -> Iterator[tuple[subprocess.Popen[str], SerialPodTransport]]:
    proc, url = start_sim()
    transport = open_pod(url)
    assert isinstance(transport, SerialPodTransport)
    try:
        yield proc, transport
    finally:
        transport.close()
        proc.kill()
        proc.wait(timeout=10)


def test_reports_info_and_a_command_round_trip(sim: tuple[subprocess.Popen[str], SerialPodTransport]) -> None:
    _, transport = sim
    counters = ReportCounters()
    samples: list[SampleReport] = []
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        data = transport.read_report(0.5)
        if data is not None:
            report = counters.decode(data)
            assert isinstance(report, SampleReport)
            samples.append(report)
    # One second of a real-time 200 Hz stream (loosely bounded: the test machine may be busy).
    assert len(samples) >= 100, len(samples)
    assert counters.bad_count == 0 and transport.bad_frame_count == 0
    seqs = [s.seq for s in samples]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    stamps_us = [s.t_pod_us for s in samples]
    steps_us = [b - a for a, b in itertools.pairwise(stamps_us)]
    assert all(step > 0 for step in steps_us)
    mean_step_us = sum(steps_us) / len(steps_us)
    assert mean_step_us == pytest.approx(1e6 / REPORT_RATE_HZ, rel=0.02)
    assert all(s.body_location is BodyLocation.PELVIS for s in samples)

    client = PodClient(transport)
    info = client.info()
    assert info.serial == SIM_SERIAL
    assert info.hardware is Hardware.SIMULATOR
    assert info.body_location is BodyLocation.PELVIS
    assert info.report_rate_hz == REPORT_RATE_HZ

    result = client.command(Command.SET_BODY_LOCATION, args_set_body_location(BodyLocation.HEAD))
    assert result.command == Command.SET_BODY_LOCATION and result.status is CommandStatus.OK
    assert client.info().body_location is BodyLocation.HEAD
    # Reports generated after the command carry the new location; none were lost around it.
    later = []
    while len(later) < 40:
        data = transport.read_report(1.0)
        assert data is not None
        report = counters.decode(data)
        assert isinstance(report, SampleReport)
        later.append(report)
    assert later[0].seq == seqs[-1] + 1
    assert later[-1].body_location is BodyLocation.HEAD

    with pytest.raises(CommandFailed, match="BAD_ARGUMENT"):
        client.command(Command.SET_BODY_LOCATION, bytes([42]))


def test_killed_simulator_is_a_disconnect(sim: tuple[subprocess.Popen[str], SerialPodTransport]) -> None:
    proc, transport = sim
    assert transport.read_report(1.0) is not None
    proc.kill()
    proc.wait(timeout=10)
    with pytest.raises(PodDisconnected):
        for _ in range(10_000):
            transport.read_report(1.0)
