"""record -> replay -> export, end to end: the real `sipose demo --record` (six pod-sim processes, the
simulated camera, the recorder process), then the real `sipose replay`, `sipose export` and `sipose recover`
commands in their own processes, checked against the recording with our own readers."""

from __future__ import annotations

import csv
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from edge.body.fk import forward_kinematics
from edge.body.rotations import axis_angle_to_matrix, quat_to_matrix, rotation_angle_deg
from edge.body.shape import BodyShape
from edge.body.skeleton import JOINT_NAMES, PARENTS
from edge.mocap.retarget import load_motion
from edge.pods.protocol import BodyLocation, SampleFlags, SampleReport
from edge.recording import RecordingError
from edge.recording.export import export_recording, filled_frame_index, tick_rate_hz
from edge.recording.reader import Recording, read_recording
from edge.recording.writer import Recorder

SECONDS = 4.0
RAW_TOPICS = ("/pods/samples", "/camera/keypoints2d", "/camera/keypoints3d")
# AMASS's layout, with our shape in place of SMPL betas (no made-up `betas`)
NPZ_KEYS = set(
    "poses trans mocap_framerate bone_lengths_m joint_names parents up_axis t_pose_s contact".split()
)


def sipose(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "edge.cli", *map(str, args)], capture_output=True, text=True, timeout=120
    )


def ok(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 0, proc.stderr + proc.stdout
    return proc.stdout


def messages_by_topic(path: Path) -> dict[str, list[bytes]]:
    """Every message's payload per topic, through mcap's seeking reader (which refuses a broken file)."""
    out: dict[str, list[bytes]] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(message.data)
    return out


def tick_slots(t_pose_s: np.ndarray) -> np.ndarray:
    """Each pose's tick number after the first pose (the pipeline ticks at 60 Hz)."""
    return np.rint((t_pose_s - t_pose_s[0]) * 60.0).astype(int)


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Recording:
    """The demo's own recording of a live run."""
    out = tmp_path_factory.mktemp("demo")
    ok(sipose("demo", "--record", "--seconds", SECONDS, "--out", out))
    files = sorted((out / "recordings").glob("*.mcap"))
    assert len(files) == 1, files
    recording = read_recording(files[0])
    assert len(recording.poses) > 100 and recording.calibration is not None
    return recording


@pytest.fixture(scope="module")
def replayed(live: Recording) -> tuple[Path, str]:
    out = live.path.with_name("replayed.mcap")
    return out, ok(sipose("replay", live.path, "--out", out))


def test_replay_copies_the_inputs_and_reproduces_the_live_poses(live: Recording, replayed) -> None:
    path, stdout = replayed
    n = len(live.poses)
    assert f"ticks: {n}, poses: {n}" in stdout
    speed = re.search(r"([0-9.]+)x real time", stdout)
    assert speed is not None and float(speed.group(1)) > 1.0, stdout  # offline is faster than live

    source, output = messages_by_topic(live.path), messages_by_topic(path)
    for topic in RAW_TOPICS:  # the raw inputs, byte for byte and in order
        assert len(output[topic]) == len(source[topic]) > 0, topic
        assert output[topic] == source[topic], topic
    assert output["/calibration"] == source["/calibration"]
    assert len(output["/pose"]) == n and len(output["/model"]) == 1

    again = read_recording(path)
    np.testing.assert_array_equal(again.poses.t_pose_s, live.poses.t_pose_s)
    # Not bit-identical: a live tick saw only the pod samples that had arrived by then, and took camera
    # keypoints by when they arrived; the replay has every sample at its clock-fitted time and takes the
    # keypoints by their capture time. Measured here over two runs: mean joint angle 0 to 0.14 deg (worst
    # frame 1.1 deg), root 0 to 0.9 mm mean (worst 18 mm) on a quiet machine; 24 mm mean in a CI run on a
    # loaded one, where more live ticks ran before a pod's sample was in (the tracker carries a difference
    # until the camera pulls it back). The bounds allow for a busy CI machine. With encoding v2 the pose
    # follows each camera frame's keypoints (the IK), so a tick that took a neighbouring camera frame
    # differs more: a worst frame of 10.2 deg (mean over the joints) in a CI run.
    angle_deg = rotation_angle_deg(
        quat_to_matrix(again.poses.quat_local_wxyz), quat_to_matrix(live.poses.quat_local_wxyz)
    )  # (T, 24)
    root_err_m = np.linalg.norm(again.poses.root_pos_m - live.poses.root_pos_m, axis=-1)
    assert angle_deg.mean() < 2.0 and angle_deg.mean(axis=1).max() < 15.0
    assert root_err_m.mean() < 0.06 and root_err_m.max() < 0.30


def test_bvh_export_of_the_replay_has_the_recorded_joints(replayed, tmp_path: Path) -> None:
    path, _ = replayed
    recording = read_recording(path)
    poses, shape = recording.poses, BodyShape(recording.calibration.bone_lengths_m)
    out = tmp_path / "replayed.bvh"
    stdout = ok(sipose("export", path, "--format", "bvh", "--out", out))
    assert f"wrote {out}" in stdout

    # One frame per 60 Hz tick: a tick the pipeline skipped holds the pose before it.
    slots = tick_slots(poses.t_pose_s)
    assert np.all(np.diff(slots) >= 1)
    pose_of_frame = np.repeat(np.arange(len(poses)), np.diff(np.append(slots, slots[-1] + 1)))
    filled = len(pose_of_frame) - len(poses)
    assert (f"({filled} hold" in stdout) == (filled > 0), stdout

    motion = load_motion(out)
    assert motion.source == "sipose" and motion.n_frames == len(pose_of_frame)
    np.testing.assert_allclose(motion.shape.bone_lengths_m, shape.bone_lengths_m, atol=1e-3)
    pos_bvh_m, _ = forward_kinematics(motion.rot_local, motion.shape, motion.root_pos_m)
    pos_rec_m, _ = forward_kinematics(quat_to_matrix(poses.quat_local_wxyz), shape, poses.root_pos_m)
    assert np.abs(pos_bvh_m - pos_rec_m[pose_of_frame]).max() < 1e-3


def test_npz_export_is_amass_style(live: Recording, tmp_path: Path) -> None:
    out = tmp_path / "live.npz"
    ok(sipose("export", live.path, "--format", "npz", "--out", out))
    n = len(live.poses)
    with np.load(out, allow_pickle=False) as npz:
        data = {key: npz[key] for key in npz.files}
    assert set(data) == NPZ_KEYS
    assert data["poses"].shape == (n, 72) and data["trans"].shape == (n, 3)
    assert float(data["mocap_framerate"]) == 60.0 and str(data["up_axis"]) == "y"
    np.testing.assert_allclose(
        axis_angle_to_matrix(data["poses"].reshape(n, 24, 3)), quat_to_matrix(live.poses.quat_local_wxyz),
        atol=1e-9,
    )  # fmt: skip
    np.testing.assert_array_equal(data["trans"], live.poses.root_pos_m)
    np.testing.assert_array_equal(data["t_pose_s"], live.poses.t_pose_s)
    np.testing.assert_array_equal(data["contact"], live.poses.contact)
    np.testing.assert_array_equal(data["bone_lengths_m"], live.calibration.bone_lengths_m)
    assert data["joint_names"].tolist() == list(JOINT_NAMES) and data["parents"].tolist() == list(PARENTS)


def test_csv_export_holds_every_pose(live: Recording, tmp_path: Path) -> None:
    out = tmp_path / "live.csv"
    ok(sipose("export", live.path, "--format", "csv", "--out", out))
    with out.open(newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert header[:9] == ["seq", "t_pose_s", "flags", "confidence", "root_x_m", "root_y_m", "root_z_m",
                          "contact_l", "contact_r"]  # fmt: skip
    assert header[9:13] == ["Pelvis_qw", "Pelvis_qx", "Pelvis_qy", "Pelvis_qz"]
    assert header[-1] == "R_Hand_qz" and len(header) == 9 + 24 * 4
    assert len(body) == len(live.poses)
    values = np.array(body, dtype=np.float64)  # (T, 105)
    p = live.poses
    np.testing.assert_array_equal(values[:, 0], p.seq)
    np.testing.assert_array_equal(values[:, 1], p.t_pose_s)  # floats written to round-trip exactly
    np.testing.assert_array_equal(values[:, 2], p.flags)
    np.testing.assert_array_equal(values[:, 3], p.confidence)
    np.testing.assert_array_equal(values[:, 4:7], p.root_pos_m)
    np.testing.assert_array_equal(values[:, 7:9], p.contact)
    np.testing.assert_array_equal(values[:, 9:].reshape(-1, 24, 4), p.quat_local_wxyz)


def one_line_error(proc: subprocess.CompletedProcess[str], needle: str) -> None:
    assert proc.returncode == 1, proc.stderr + proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sipose: error: ") and needle in lines[0], proc.stderr


def test_bad_input_exits_1_with_one_line(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    one_line_error(sipose("export", text, "--format", "bvh"), "not an MCAP file")
    one_line_error(sipose("replay", text), "not an MCAP file")

    # A real recording of pod samples only: the pipeline never ran, so nothing to export.
    with Recorder(tmp_path / "pods") as recorder:
        for seq in range(200):
            quat, acc, gyr = (1.0, 0.0, 0.0, 0.0), (0.0, 9.81, 0.0), (0.0, 0.0, 0.0)
            report = SampleReport(
                seq, seq * 5000, SampleFlags.TIME_SYNCED, quat, acc, gyr, 30.0, 0, BodyLocation.PELVIS
            )
            recorder.write_pod_sample("pod0", BodyLocation.PELVIS, report, 100.0 + seq / 200)
        recorder.flush_pod_batches()
    (pods_only,) = recorder.status().files
    assert read_recording(pods_only).messages_by_topic["/pods/samples"] > 0
    one_line_error(sipose("export", pods_only, "--format", "csv"), "holds no poses")
    one_line_error(sipose("replay", pods_only), "holds no calibration")
    assert not list((tmp_path / "pods").glob("*.csv*"))  # no half-written output left behind


def test_a_recovered_truncated_recording_still_exports(live: Recording, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    shutil.copyfile(live.path, cut)
    # The poses begin after the T-pose calibration, 53-55 % into the demo file's bytes (measured); a cut at
    # 60 % kept as few as 17 poses on a loaded machine, so cut at 70 %: well inside the pose phase.
    with cut.open("r+b") as f:
        f.truncate(int(cut.stat().st_size * 0.7))
    assert "did not end cleanly" in ok(sipose("recover", cut))
    recovered = tmp_path / "cut.recovered.mcap"
    stdout = ok(sipose("export", recovered, "--format", "csv"))
    assert f"wrote {tmp_path / 'cut.recovered.csv'}" in stdout
    with (tmp_path / "cut.recovered.csv").open(newline="") as f:
        body = list(csv.reader(f))[1:]
    # what survived is the start of the session: a prefix of the full recording's poses
    assert 0 < len(body) < len(live.poses)
    np.testing.assert_array_equal(np.array(body, dtype=float)[:, 1], live.poses.t_pose_s[: len(body)])


def test_tick_rate_and_hold_frames_from_the_tick_times() -> None:
    ticks = np.array([0, 1, 3, 5, 7, 9, 10, 12])  # most steps are skipped ticks: the median step is 2
    t_s = 100.0 + ticks / 60.0
    assert tick_rate_hz(t_s) == 60.0
    assert filled_frame_index(t_s, 60.0).tolist() == [0, 1, 1, 2, 2, 3, 3, 4, 4, 5, 6, 6, 7]
    assert tick_rate_hz(t_s[:1]) == 60.0 and filled_frame_index(t_s[:1], 60.0).tolist() == [0]


def test_export_api_reports_progress_and_counts(live: Recording, tmp_path: Path) -> None:
    calls: list[tuple[int, int]] = []
    result = export_recording(
        live.path, "bvh", tmp_path / "x.bvh", lambda done, total: calls.append((done, total))
    )
    slots = tick_slots(live.poses.t_pose_s)
    assert result.frames == slots[-1] + 1 and result.filled_frames == result.frames - len(live.poses)
    assert result.rate_hz == 60.0 and result.out == tmp_path / "x.bvh" and result.out.is_file()
    assert result.seconds == pytest.approx(live.poses.t_pose_s[-1] - live.poses.t_pose_s[0])
    assert calls and calls[-1] == (result.frames, result.frames)
    assert [done for done, _ in calls] == sorted(done for done, _ in calls)
    with pytest.raises(RecordingError, match="expected one of bvh, npz, csv"):
        export_recording(live.path, "fbx")


def test_replay_is_deterministic(live: Recording, replayed, tmp_path: Path) -> None:
    """The same recording and model give the same poses, bit for bit: whatever differs from the live run
    is what only the live run knew, never the replay itself."""
    from edge.recording.replay import replay_recording

    first = read_recording(replayed[0]).poses
    again = read_recording(replay_recording(live.path, tmp_path / "again.mcap").out).poses
    np.testing.assert_array_equal(again.quat_local_wxyz, first.quat_local_wxyz)
    np.testing.assert_array_equal(again.root_pos_m, first.root_pos_m)
