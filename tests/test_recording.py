"""The MCAP recorder and `sipose recover` on real files, real filesystems and real killed processes."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from edge.output.pose import PoseFrame
from edge.pods.protocol import BodyLocation, SampleFlags, SampleReport
from edge.recording import RecordingError
from edge.recording.process import RecorderProcess
from edge.recording.reader import read_recording
from edge.recording.recover import recover_mcap
from edge.recording.writer import (
    STATE_CLOSED,
    STATE_DISK_FULL,
    STATE_ERROR,
    STATE_RECORDING,
    Recorder,
    RecorderSettings,
)

REPO = Path(__file__).resolve().parent.parent
LOCATIONS = [loc for loc in BodyLocation if loc != BodyLocation.UNASSIGNED]


def sample(seq: int, quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)) -> SampleReport:
    return SampleReport(
        seq=seq,
        t_pod_us=seq * 5000,
        flags=SampleFlags.TIME_SYNCED,
        quat_world_from_sensor=quat,
        acc_world_mps2=(0.1, -0.2, 0.3),
        gyr_sensor_rps=(0.01, 0.02, -0.03),
        temperature_c=31.5,
        dropped_count=0,
        body_location=BodyLocation.PELVIS,
    )


def pose(seq: int) -> PoseFrame:
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (24, 1))
    quat[1] = [math.cos(0.1 * seq), math.sin(0.1 * seq), 0.0, 0.0]
    return PoseFrame.from_quat(
        quat,
        seq=seq,
        t_pose_s=seq / 60,
        t_host_s=time.monotonic(),
        root_pos_m=[0.0, 0.9, 2.0],
        root_vel_mps=[0.1, 0.0, 0.0],
        contact=[1.0, 0.0],
        confidence=0.8,
    )


def read_back(path: Path) -> list[tuple[str, int, bytes]]:
    """Every message of a valid MCAP via the seeking reader (which refuses unfinished files)."""
    with path.open("rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()]


def n_items(messages: list[tuple[str, int, bytes]]) -> int:
    """Samples and other messages: a /pods/samples message carries a batch of samples."""
    return sum(len(json.loads(d)["seq"]) if t == "/pods/samples" else 1 for t, _, d in messages)


def run_recover(*args: str) -> subprocess.CompletedProcess[str]:
    """`sipose recover` in a real process, through cli_record.register like edge.cli does."""
    harness = textwrap.dedent(
        """
        import argparse, sys
        from edge import cli_record
        from edge.cli import CliError
        parser = argparse.ArgumentParser(prog="sipose")
        cli_record.register(parser.add_subparsers(dest="group", required=True))
        args = parser.parse_args(sys.argv[1:])
        try:
            sys.exit(args.func(args))
        except CliError as exc:
            print(f"sipose: error: {exc}", file=sys.stderr)
            sys.exit(exc.exit_code)
        """
    )
    return subprocess.run(
        [sys.executable, "-c", harness, "recover", *args], capture_output=True, text=True, timeout=120
    )


# --- 1. SIGKILL while recording at the kit's rates ----------------------------------------------------

WRITER_SCRIPT = """
import sys, time
import numpy as np
from edge.output.pose import PoseFrame
from edge.pods.protocol import BodyLocation, SampleFlags, SampleReport
from edge.recording.process import RecorderProcess
from edge.recording.writer import Recorder, RecorderSettings

rec = (RecorderProcess if sys.argv[2] == "process" else Recorder)(sys.argv[1], RecorderSettings())
child = getattr(rec, "pid", 0)
pods = [(f"pod{i}", loc) for i, loc in enumerate(l for l in BodyLocation if l != BodyLocation.UNASSIGNED)]
quat = np.tile([1.0, 0.0, 0.0, 0.0], (24, 1))
t0 = time.monotonic()
n_pod = n_pose = handed = 0
next_report = t0
while True:
    now = time.monotonic()
    while n_pod < int((now - t0) * 200):
        for serial, loc in pods:
            rep = SampleReport(n_pod, n_pod * 5000, SampleFlags.TIME_SYNCED, (1.0, 0.0, 0.0, 0.0),
                               (0.1, 0.2, 0.3), (0.01, 0.02, 0.03), 30.0, 0, loc)
            rec.write_pod_sample(serial, loc, rep, now)
            handed += 1
        n_pod += 1
    while n_pose < int((now - t0) * 60):
        rec.write_pose(PoseFrame.from_quat(quat, seq=n_pose, t_pose_s=n_pose / 60, t_host_s=now,
                       root_pos_m=[0, 0.9, 2], root_vel_mps=[0, 0, 0], contact=[1, 0], confidence=0.9))
        handed += 1
        n_pose += 1
    if now >= next_report:
        st = rec.status()
        print(handed, time.time_ns(), st.bytes_written, st.fsync_count, f"{st.fsync_total_s:.6f}",
              f"{st.fsync_max_s:.6f}", st.state, child, flush=True)
        next_report += 0.1
    time.sleep(0.001)
"""


def _start_writer(folder: Path, kind: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", WRITER_SCRIPT, str(folder), kind],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )


def _read_reports(proc: subprocess.Popen[str], seconds: float) -> list[list[str]]:
    assert proc.stdout is not None
    reports: list[list[str]] = []
    t_start = time.monotonic()
    while time.monotonic() - t_start < seconds:
        line = proc.stdout.readline()
        if not line:
            break
        reports.append(line.split())
    return reports


@pytest.mark.parametrize("kind", ["thread", "process"])
def test_sigkill_loses_at_most_half_a_second(tmp_path: Path, kind: str) -> None:
    """SIGKILL the process that writes the file (the capture process itself, or the appliance's own
    recording process while capture goes on): `sipose recover` keeps all but at most 0.5 s."""
    folder = tmp_path / "rec"
    proc = _start_writer(folder, kind)
    after_kill: list[list[str]] = []
    try:
        reports = _read_reports(proc, 3.0)
        if kind == "process":
            os.kill(int(reports[-1][7]), signal.SIGKILL)  # the recording process, not the capture
            after_kill = _read_reports(proc, 1.0)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert len(reports) >= 20, (reports, proc.stderr.read() if proc.stderr else "")
    if kind == "process":  # capture went on, and it says the recording stopped
        assert len(after_kill) >= 5 and int(after_kill[-1][0]) > int(reports[-1][0])
        assert after_kill[-1][6] == STATE_ERROR
    handed, t_last_ns = int(reports[-1][0]), int(reports[-1][1])
    t_first_ns = int(reports[0][1])
    files = sorted(folder.glob("*.mcap"))
    assert len(files) == 1
    with pytest.raises(McapError):  # an unfinished file: the seeking reader refuses it
        read_back(files[0])

    out = tmp_path / "salvaged.mcap"
    done = run_recover(str(files[0]), "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "did not end cleanly" in done.stdout
    messages = read_back(out)  # valid now
    kept_end_ns = max(t for _, t, _ in messages)
    loss_s = (t_last_ns - kept_end_ns) / 1e9
    assert f"kept {len(messages)} messages" in done.stdout
    assert loss_s <= 0.5, f"lost {loss_s:.3f} s of data"
    kept = n_items(messages)
    assert kept >= handed * 0.8  # most of what was handed over, not just a time stamp
    topics = {topic for topic, _, _ in messages}
    assert topics == {"/pods/samples", "/pose"}
    pose_msgs = [json.loads(d) for t, _, d in messages if t == "/pose"]
    assert [m["seq"] for m in pose_msgs] == list(range(len(pose_msgs)))  # nothing torn in the middle
    span_s = (t_last_ns - t_first_ns) / 1e9
    mb = int(reports[-1][2]) / 1e6
    print(
        f"\nSIGKILL ({kind}) loss {loss_s:.3f} s; kept {kept} samples+poses of {handed} handed; "
        f"{handed / span_s:.0f} msg/s; {mb / span_s * 60:.2f} MB/min; "
        f"fsync n={reports[-1][3]} total={float(reports[-1][4]) * 1e3:.2f} ms "
        f"max={float(reports[-1][5]) * 1e3:.2f} ms"
    )


def test_killed_capture_process_leaves_a_finished_file(tmp_path: Path) -> None:
    """The capture process dies; its recording process reads end-of-file and finishes the file."""
    folder = tmp_path / "rec"
    proc = _start_writer(folder, "process")
    try:
        reports = _read_reports(proc, 1.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    child = int(reports[-1][7])
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and Path(f"/proc/{child}").exists():
        time.sleep(0.05)
    files = sorted(folder.glob("*.mcap"))
    messages = read_back(files[0])  # the seeking reader accepts it: finished
    assert n_items(messages) >= int(reports[-1][0]) * 0.8


def test_recorder_process_round_trip_and_status(tmp_path: Path) -> None:
    with RecorderProcess(tmp_path) as rec:
        for i in range(300):
            rec.write_pod_sample("pod0", BodyLocation.PELVIS, sample(i), i / 200)
        rec.write_pose(pose(0))
        rec.write_pod_sample("pod0", BodyLocation.PELVIS, sample(300, quat=(math.nan, 0.0, 0.0, 0.0)), 1.5)
        rec.flush()
        deadline = time.monotonic() + 20
        while (live := rec.status()).messages < 31 and time.monotonic() < deadline:
            time.sleep(0.05)
    final = rec.status()
    # 300 samples in batches of 10 (more batches if the writes took longer than a batch's 0.1 s wait)
    assert live.state == STATE_RECORDING and live.path is not None and 31 <= live.messages <= 62
    assert final.state == STATE_CLOSED and final.messages == live.messages and final.dropped_messages == 1
    assert "non-finite" in final.last_error
    got = read_recording(final.files[0])
    assert got.pods["PELVIS"].seq.tolist() == list(range(300)) and len(got.poses) == 1
    assert sum(got.messages_by_topic.values()) == final.messages and got.end.ended_cleanly


def test_status_read_from_several_threads_while_recording(tmp_path: Path) -> None:
    # The status page, the service loop and the sender thread all read the child's reports; they must never
    # read the same Connection at once (that interleaves two messages: a corrupt pickle, seen once).
    errors: list[BaseException] = []
    stop = threading.Event()

    def poll_status(rec: RecorderProcess) -> None:
        try:
            while not stop.is_set():
                rec.status()
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    with RecorderProcess(tmp_path) as rec:
        readers = [threading.Thread(target=poll_status, args=(rec,)) for _ in range(3)]
        for reader in readers:
            reader.start()
        for i in range(2000):
            rec.write_pod_sample("pod0", BodyLocation.PELVIS, sample(i), i / 200)
            if i % 100 == 0:
                rec.flush()
        rec.flush()
        deadline = time.monotonic() + 20
        while rec.status().messages < 200 and time.monotonic() < deadline:
            time.sleep(0.01)
        stop.set()
        for reader in readers:
            reader.join(timeout=10)
        # a torn message shows as an exception, or as a reader stuck waiting for bytes that never come
        assert not any(reader.is_alive() for reader in readers), "a status() read hung"
    assert not errors, errors
    assert rec.status().messages >= 200


# --- 2. a real filesystem fills up ---------------------------------------------------------------------


def _mount_tmpfs(where: Path, options: str) -> None:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root and mount(8) to mount a small tmpfs")
    where.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")


def _umount(where: Path) -> None:
    subprocess.run(["umount", str(where)], capture_output=True)


def test_disk_full_stops_cleanly_and_capture_goes_on(tmp_path: Path) -> None:
    card = tmp_path / "card"
    _mount_tmpfs(card, "size=256k")
    try:
        rec = Recorder(card / "recordings", RecorderSettings(compression="none", fsync_interval_s=0.01))
        capture_ticks = 0
        for seq in range(20000):  # the capture loop: it must never see an exception
            for i, loc in enumerate(LOCATIONS):
                rec.write_pod_sample(f"pod{i}", loc, sample(seq), time.monotonic())
            if seq % 3 == 0:
                rec.write_pose(pose(seq // 3))
            capture_ticks += 1
            if rec.status().state != STATE_RECORDING and capture_ticks > seq:
                break
        st = rec.status()
        assert st.state == STATE_DISK_FULL, st
        assert "No space left" in st.last_error and str(card) in st.last_error
        for seq in range(100):  # still capturing after the stop
            rec.write_pod_sample("pod0", LOCATIONS[0], sample(seq), time.monotonic())
            rec.write_pose(pose(seq))
        after = rec.status()
        # 100 poses and 100 samples in batches of 10 (+1: the batch in progress at the stop)
        assert 110 <= after.dropped_messages - st.dropped_messages <= 125
        assert after.messages == st.messages
        assert rec.close().state == STATE_DISK_FULL

        out = tmp_path / "salvaged.mcap"
        result = recover_mcap(st.path, out)  # type: ignore[arg-type]
        assert not result.ended_cleanly
        kept = read_back(out)
        assert len(kept) == result.messages_kept
        # everything but the chunk being written when the disk filled (16 KiB of ~280 B messages); the
        # message whose write hit ENOSPC is counted as dropped but may have made it (+1)
        assert st.messages - 70 <= result.messages_kept <= st.messages + 1, (
            result.messages_kept,
            st.messages,
        )
        assert st.bytes_written > 200_000
    finally:
        _umount(card)


# --- 3. read-only and removed folders -------------------------------------------------------------------


def test_read_only_folder_stops_with_clear_state(tmp_path: Path) -> None:
    card = tmp_path / "ro"
    _mount_tmpfs(card, "size=64k,ro")
    try:
        rec = Recorder(card / "recordings")
        st = rec.status()
        assert st.state == STATE_ERROR
        assert "Read-only file system" in st.last_error and "recordings" in st.last_error
        rec.write_pose(pose(0))
        assert rec.status().dropped_messages == 1
        assert rec.close().state == STATE_ERROR
    finally:
        _umount(card)


def test_removed_folder_stops_with_clear_state(tmp_path: Path) -> None:
    folder = tmp_path / "rec"
    rec = Recorder(folder, RecorderSettings(fsync_interval_s=0.02))
    rec.write_pose(pose(0))
    shutil.rmtree(folder)  # the card was pulled, or someone cleaned up under us
    t_end = time.monotonic() + 1.0
    seq = 1
    while rec.status().state == STATE_RECORDING and time.monotonic() < t_end:
        rec.write_pose(pose(seq))
        seq += 1
        time.sleep(0.001)
    st = rec.status()
    assert st.state == STATE_ERROR
    assert "removed" in st.last_error and str(folder) in st.last_error
    rec.write_pose(pose(seq))
    assert rec.status().dropped_messages >= 2


def test_unencodable_message_is_a_counted_drop(tmp_path: Path) -> None:
    with Recorder(tmp_path) as rec:
        rec.write_pod_sample("pod0", LOCATIONS[0], sample(0, quat=(math.nan, 0.0, 0.0, 0.0)), 0.0)
        rec.write_pod_sample("pod0", LOCATIONS[0], sample(1), 0.0)
        st = rec.status()
    assert st.dropped_messages == 1 and st.messages == 1 and "/pods/sample" in st.last_error
    assert len(read_back(st.path)) == 1  # type: ignore[arg-type]


def test_settings_reject_bad_values() -> None:
    with pytest.raises(RecordingError, match="chunk_size_bytes"):
        RecorderSettings(chunk_size_bytes=10)
    with pytest.raises(RecordingError, match="compression"):
        RecorderSettings(compression="brotli")


# --- rotation: every file stands alone ----------------------------------------------------------------


def test_rotation_repeats_metadata_and_each_file_is_valid(tmp_path: Path) -> None:
    from edge.camera.source import StereoCalibration

    cam = StereoCalibration(np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]), 0.075, 640, 480)
    rec = Recorder(tmp_path, RecorderSettings(rotate_after_s=0.15))
    rec.write_metadata(camera_calibration=cam, model_name="sip-small", model_version={"onnx_sha": "abc"})
    for seq in range(30):
        rec.write_pose(pose(seq))
        time.sleep(0.01)
    st = rec.close()
    assert st.state == STATE_CLOSED and len(st.files) >= 2
    seqs: list[int] = []
    for path in st.files:
        messages = read_back(path)
        topics = [t for t, _, _ in messages]
        assert topics[:2] == ["/camera/calibration", "/model"], topics[:3]
        assert json.loads(messages[1][2]) == {"name": "sip-small", "version": {"onnx_sha": "abc"}}
        assert json.loads(messages[0][2])["baseline_m"] == 0.075
        seqs += [json.loads(d)["seq"] for t, _, d in messages if t == "/pose"]
    assert seqs == list(range(30))


# --- 4. recover: not MCAP, and a complete file ---------------------------------------------------------


def test_recover_refuses_a_file_that_is_not_mcap(tmp_path: Path) -> None:
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("these are not the bytes you are looking for\n")
    done = run_recover(str(bogus))
    assert done.returncode == 1
    assert "not an MCAP file" in done.stderr and str(bogus) in done.stderr
    assert not (tmp_path / "notes.recovered.mcap").exists()


def test_recover_keeps_everything_of_a_complete_file(tmp_path: Path) -> None:
    from edge.camera.source import StereoKeypoints
    from edge.perception.stage import LiftedKeypoints

    with Recorder(tmp_path / "rec") as rec:
        rec.write_metadata(model_name="m", model_version={"v": 1})
        for seq in range(500):
            rec.write_pod_sample(f"pod{seq % 6}", LOCATIONS[seq % 6], sample(seq), seq / 200)
            if seq % 10 == 0:
                xy = np.full((17, 2), 100.0 + seq)
                conf = np.linspace(0, 1, 17)
                rec.write_keypoints(
                    StereoKeypoints(seq / 200, xy, conf, xy - 5, conf),
                    LiftedKeypoints(seq / 200, np.ones((17, 3)), np.zeros((17, 3)), conf),
                )
                rec.write_pose(pose(seq // 10))
    source = rec.status().path
    assert source is not None
    original = read_back(source)
    topics = [t for t, _, _ in original]
    assert n_items(original) == 1 + 500 + 50 * 3 and topics.count("/pose") == 50
    done = run_recover(str(source))
    assert done.returncode == 0, done.stderr
    assert f"kept {len(original)} messages" in done.stdout and "source ended cleanly" in done.stdout
    recovered = read_back(source.with_suffix(".recovered.mcap"))
    assert recovered == original


def test_writes_are_queued_and_a_full_queue_drops_counted(tmp_path: Path) -> None:
    # The recorder is a pipeline sink (send) and never blocks its callers: with a one-message queue and a
    # burst of writes, the ones that do not fit are dropped and counted, the rest reach the file.
    rec = Recorder(tmp_path, RecorderSettings(queue_messages=1))
    for seq in range(200):
        rec.send(pose(seq))
    st = rec.close()
    assert st.messages + st.dropped_messages == 200 and st.messages >= 1
    assert "queue full" in st.last_error or st.dropped_messages == 0
    kept = [topic for topic, _, _ in read_back(st.path)]  # type: ignore[arg-type]
    assert kept.count("/pose") == st.messages


def test_recorder_process_on_a_full_card_stops_with_a_clear_status(tmp_path: Path) -> None:
    """The appliance's recorder (its own process) on a real small filesystem: the card fills, the child
    stops cleanly and says why, and the capture side keeps writing without an exception."""
    card = tmp_path / "card"
    _mount_tmpfs(card, "size=256k")
    try:
        rec = RecorderProcess(
            card / "recordings", RecorderSettings(compression="none", fsync_interval_s=0.01)
        )
        deadline = time.monotonic() + 30
        seq = 0
        while (st := rec.status()).state == STATE_RECORDING and time.monotonic() < deadline:
            for _ in range(50):
                for i, loc in enumerate(LOCATIONS):
                    rec.write_pod_sample(f"pod{i}", loc, sample(seq), time.monotonic())
                rec.write_pose(pose(seq))
                seq += 1
            time.sleep(0.01)
        assert st.state == STATE_DISK_FULL, st
        assert "No space left" in st.last_error and str(card) in st.last_error
        for _ in range(100):  # capture goes on
            rec.write_pose(pose(seq))
            seq += 1
        final = rec.close()
        assert final.state == STATE_DISK_FULL and final.dropped_messages > 0
        result = recover_mcap(final.path, tmp_path / "salvaged.mcap")  # type: ignore[arg-type]
        assert result.messages_kept > 100
    finally:
        _umount(card)


def test_fast_message_walk_equals_mcaps_stream_reader(tmp_path: Path) -> None:
    """reader.iter_messages unpacks records itself (speed); it must see exactly what mcap's StreamReader
    sees, on a finished file and on files cut anywhere, and say the same about how they end."""
    from mcap.records import Channel, Message

    from edge.recording.reader import StreamEnd, iter_messages, stream_records

    with Recorder(tmp_path / "rec", RecorderSettings(chunk_size_bytes=4096)) as rec:
        rec.write_metadata(model_name="m", model_version={"v": 1})
        for seq in range(600):
            rec.write_pod_sample(f"pod{seq % 6}", LOCATIONS[seq % 6], sample(seq), seq / 200)
            if seq % 10 == 0:
                rec.write_pose(pose(seq // 10))
    source = rec.status().path
    assert source is not None
    data = source.read_bytes()

    def reference(path: Path, end: StreamEnd) -> list[tuple[str, int, bytes]]:
        topics: dict[int, str] = {}
        out = []
        with path.open("rb") as src:
            for r in stream_records(src, end):
                if isinstance(r, Channel):
                    topics.setdefault(r.id, r.topic)
                elif isinstance(r, Message) and r.channel_id in topics:
                    out.append((topics[r.channel_id], r.log_time, r.data))
        return out

    for cut in (len(data), len(data) - 3, *range(9, len(data), 997)):
        path = tmp_path / f"cut-{cut}.mcap"
        path.write_bytes(data[:cut])
        fast_end, ref_end = StreamEnd(), StreamEnd()
        assert list(iter_messages(path, fast_end)) == reference(path, ref_end), cut
        assert fast_end.ended_cleanly == ref_end.ended_cleanly, cut
    assert fast_end.ended_cleanly is False and len(list(iter_messages(source))) == 1 + 60 + 60


def test_a_quiet_pods_partial_batch_goes_out_within_its_age(tmp_path: Path) -> None:
    """A pod that stops sending (unplugged) does not leave its last samples waiting for a full batch: they go
    out once the batch is POD_BATCH_MAX_AGE_S old, carried by any other pod's next sample."""
    from edge.recording.writer import POD_BATCH_MAX_AGE_S

    with Recorder(tmp_path) as rec:
        for seq in range(3):
            rec.write_pod_sample("quiet", LOCATIONS[0], sample(seq), seq / 200)
        time.sleep(1.5 * POD_BATCH_MAX_AGE_S)
        rec.write_pod_sample("other", LOCATIONS[1], sample(0), 1.0)
        rec._queue.join()  # what reached the writer, without the flush that status() would do
        written = rec._messages
        assert written == 1  # the quiet pod's 3 samples, as one message; the other pod's batch waits
    kept = read_back(rec.status().path)  # type: ignore[arg-type]
    quiet = [json.loads(d) for t, _, d in kept if t == "/pods/samples" and json.loads(d)["serial"] == "quiet"]
    assert [m["seq"] for m in quiet] == [[0, 1, 2]]
