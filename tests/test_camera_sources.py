"""Camera sources on real files and real depthai/OpenCV objects: calibration, URLs, rectification, the
UVC side-by-side path, replay of frames and keypoints, and the depthai host-only (ReplayVideo + Sync)
path that shares its frame conversion with the OAK-D device path."""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge.camera import depthai_source
from edge.camera.replay import FrameFolderWriter, KeypointReplay, load_keypoints, save_keypoints
from edge.camera.source import (
    CalibrationError,
    CameraConfig,
    CameraError,
    CameraNotFound,
    Rectifier,
    StereoCalibration,
    StereoFrame,
    StereoKeypoints,
    open_camera,
    rectify_raw_pair,
)
from edge.perception.lifting import lift_stereo
from edge.synth.stereo import OAK_D

dai = pytest.importorskip("depthai")

W, H = 160, 100
K_IDEAL = np.array([[120.0, 0.0, 80.0], [0.0, 120.0, 50.0], [0.0, 0.0, 1.0]])


def ideal_calibration(width_px: int = W, height_px: int = H) -> StereoCalibration:
    """A raw pair that is already rectified: same K, no distortion, no rotation, 75 mm along x."""
    k = K_IDEAL.copy()
    k[0, 2], k[1, 2] = width_px / 2, height_px / 2
    return rectify_raw_pair(k, np.zeros(5), k, np.zeros(5), np.eye(3), [-0.075, 0, 0], (width_px, height_px))


def pattern(seq: int, side: str, width_px: int = W, height_px: int = H) -> np.ndarray:
    """A grey test image that encodes the frame number and the side (right: the bar sits further left)."""
    image = np.full((height_px, width_px), 40, np.uint8)
    image[: height_px // 4, : width_px // 4] = 10 * seq % 250 + 5
    x0 = 60 if side == "left" else 50
    image[height_px // 2 :, x0 : x0 + 12] = 220
    return image


# ----- calibration -----------------------------------------------------------------------------------


def test_calibration_json_round_trip_and_rig(tmp_path: Path) -> None:
    k_l = np.array([[880.0, 0, 641], [0, 879, 399], [0, 0, 1]])
    k_r = np.array([[882.0, 0, 636], [0, 882, 404], [0, 0, 1]])
    rot = cv2.Rodrigues(np.radians([0.2, -0.4, 0.1]))[0]
    cal = rectify_raw_pair(
        k_l, [0.01, -0.02, 0, 0, 0], k_r, np.zeros(5), rot, [-0.0751, 0.0002, 0.0001], (1280, 800),
        depth_range_m=(0.3, 12.0), name="test", rms_px=0.21, extra={"device": "x"},
    )  # fmt: skip
    assert abs(cal.baseline_m - np.linalg.norm([-0.0751, 0.0002, 0.0001])) < 1e-9
    cal.save(tmp_path / "c.json")
    back = StereoCalibration.load(tmp_path / "c.json")
    np.testing.assert_array_equal(back.intrinsics, cal.intrinsics)
    assert back.raw is not None and cal.raw is not None
    np.testing.assert_array_equal(back.raw.proj_r, cal.raw.proj_r)
    assert (back.baseline_m, back.depth_range_m, back.rms_px, back.extra) == (
        cal.baseline_m,
        (0.3, 12.0),
        0.21,
        {"device": "x"},
    )
    rig = back.rig(fps=30.0)
    assert (rig.fx_px, rig.cx_px, rig.baseline_m, rig.width_px, rig.fps) == (
        cal.intrinsics[0, 0], cal.intrinsics[0, 2], cal.baseline_m, 1280, 30.0,
    )  # fmt: skip
    np.testing.assert_array_equal(rig.intrinsics(), cal.intrinsics)
    assert StereoCalibration.from_rig(OAK_D).rig() == OAK_D


def test_calibration_rejects_bad_input(tmp_path: Path) -> None:
    good = ideal_calibration().to_json()
    with pytest.raises(CalibrationError, match=r"unknown fields \['focal'\]"):
        StereoCalibration.from_json({**good, "focal": 1})
    with pytest.raises(CalibrationError, match=r"intrinsics must be a finite array of shape \(3, 3\)"):
        StereoCalibration.from_json({**good, "intrinsics": [[1, 0], [0, 1]]})
    with pytest.raises(CalibrationError, match="baseline_m must be a positive"):
        StereoCalibration.from_json({**good, "baseline_m": -0.1})
    with pytest.raises(CalibrationError, match="format"):
        StereoCalibration.from_json({**good, "version": 99})
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="bad.json is not readable JSON"):
        StereoCalibration.load(tmp_path / "bad.json")
    with pytest.raises(CalibrationError, match="are left and right swapped"):
        rectify_raw_pair(K_IDEAL, np.zeros(5), K_IDEAL, np.zeros(5), np.eye(3), [0.075, 0, 0], (W, H))


# ----- URLs ------------------------------------------------------------------------------------------


def test_camera_urls() -> None:
    c = CameraConfig.from_url("uvc:///data/sbs.mp4?calib=/data/c.json&realtime=1")
    assert (c.scheme, c.target, c.calib_path, c.realtime) == (
        "uvc",
        "/data/sbs.mp4",
        Path("/data/c.json"),
        True,
    )
    c = CameraConfig.from_url("oakd://14442C10D13EABCE00?fps=30&size=640x400")
    assert (c.target, c.fps, c.size_px) == ("14442C10D13EABCE00", 30.0, (640, 400))
    assert CameraConfig.from_url(c.url) == c
    assert CameraConfig.from_url("oakd://").target == ""
    for bad, message in (
        ("webcam://0", "must start with one of oakd://, uvc://, replay://"),
        ("uvc://0?calibration=x", "option 'calibration=x' is not one of"),
        ("oakd://?fps=fast", "fps must be a number"),
        ("replay://", "names no folder"),
        ("replay://d?realtime=yes", "realtime must be 0 or 1"),
    ):
        with pytest.raises(CameraError, match=message):
            CameraConfig.from_url(bad)


# ----- rectification ---------------------------------------------------------------------------------


def test_rectifier_is_exact_identity_for_an_ideal_pair() -> None:
    cal = ideal_calibration()
    assert cal.raw is not None
    np.testing.assert_allclose(cal.raw.rot_rect_from_raw_l, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(cal.intrinsics, [[120, 0, 80], [0, 120, 50], [0, 0, 1]], atol=1e-9)
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (H, W), dtype=np.uint8)
    right = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    out_l, out_r = Rectifier(cal).rectify(left, right)
    np.testing.assert_array_equal(out_l, left)
    np.testing.assert_array_equal(out_r, right)
    with pytest.raises(CameraError, match="expected uint8 100x160"):
        Rectifier(cal).rectify(left[:50], right)


def _blob_centre(image: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(image > 30)
    weights = image[ys, xs].astype(np.float64)
    return np.array([np.average(xs, weights=weights), np.average(ys, weights=weights)])


def test_rectified_pair_follows_the_lifting_convention() -> None:
    """Blobs drawn at the raw (distorted, rotated) projections of known 3D points land, after
    rectification, on one row, and lift_stereo with the calibration gives the points back."""
    w, h = 640, 400
    k_l = np.array([[440.0, 0, 325], [0, 441, 197], [0, 0, 1]])
    k_r = np.array([[445.0, 0, 316], [0, 444, 205], [0, 0, 1]])
    d_l, d_r = np.array([-0.08, 0.03, 0.001, 0, 0]), np.array([-0.06, 0.02, 0, 0.001, 0])
    rot = cv2.Rodrigues(np.radians([0.8, -1.5, 0.5]))[0]
    t = np.array([-0.075, 0.001, 0.0005])
    cal = rectify_raw_pair(k_l, d_l, k_r, d_r, rot, t, (w, h), alpha=0.0)
    assert cal.raw is not None
    rectifier = Rectifier(cal)
    for p_raw_left_m in (np.array([0.1, -0.05, 1.5]), np.array([-0.3, 0.2, 3.0]), np.array([0.0, 0.0, 0.8])):
        images = []
        for k, d, rvec, tvec in ((k_l, d_l, np.zeros(3), np.zeros(3)), (k_r, d_r, cv2.Rodrigues(rot)[0], t)):
            xy, _ = cv2.projectPoints(p_raw_left_m[None], rvec, tvec, k, d)
            image = np.zeros((h, w), np.uint8)
            cv2.circle(
                image, tuple(np.round(xy.reshape(2) * 16).astype(int)), 5 * 16, 255, -1, cv2.LINE_AA, 4
            )
            images.append(cv2.GaussianBlur(image, (0, 0), 2.0))
        rect_l, rect_r = rectifier.rectify(images[0], images[1])
        xy_l, xy_r = _blob_centre(rect_l), _blob_centre(rect_r)
        assert abs(xy_l[1] - xy_r[1]) < 0.2
        p_c_m, c_c = lift_stereo(
            xy_l[None], xy_r[None], np.ones(1), np.ones(1), cal.intrinsics, cal.baseline_m, (0.3, 15.0)
        )
        p_expected_m = cal.raw.rot_rect_from_raw_l @ p_raw_left_m  # the rectified left camera's frame
        assert c_c[0] == 1.0
        assert np.linalg.norm(p_c_m[0] - p_expected_m) < 0.01 * p_raw_left_m[2] ** 2


# ----- UVC side-by-side --------------------------------------------------------------------------------


def write_side_by_side(path: Path, n_frames: int, fps: float, width_px: int = W, height_px: int = H) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (2 * width_px, height_px))
    assert writer.isOpened()
    for seq in range(n_frames):
        pair = np.hstack(
            [pattern(seq, "left", width_px, height_px), pattern(seq, "right", width_px, height_px)]
        )
        writer.write(cv2.cvtColor(pair, cv2.COLOR_GRAY2BGR))
    writer.release()


def test_uvc_video_is_split_rectified_and_stamped(tmp_path: Path) -> None:
    video, calib = tmp_path / "sbs.avi", tmp_path / "calib.json"
    write_side_by_side(video, 12, fps=25.0)
    ideal_calibration().save(calib)
    t_before_s = time.monotonic()
    with open_camera(f"uvc://{video}?calib={calib}") as camera:
        frames = list(camera)
        assert camera.ended and camera.read(0.1) is None
        assert (camera.frames, camera.dropped) == (12, 0)
    assert [f.seq for f in frames] == list(range(12))
    for f in frames:
        assert f.left.shape == (H, W, 3) and f.left.dtype == np.uint8
        np.testing.assert_array_equal(f.left[..., 0], pattern(f.seq, "left"))  # FFV1 is lossless
        np.testing.assert_array_equal(f.right[..., 1], pattern(f.seq, "right"))
    t_host_s = np.array([f.t_host_s for f in frames])
    np.testing.assert_allclose(np.diff(t_host_s), 1 / 25.0, atol=1e-6)
    assert t_before_s <= t_host_s[0] <= time.monotonic()


def test_uvc_realtime_pacing_and_timeouts(tmp_path: Path) -> None:
    video, calib = tmp_path / "sbs.avi", tmp_path / "calib.json"
    write_side_by_side(video, 5, fps=20.0)
    ideal_calibration().save(calib)
    with open_camera(f"uvc://{video}?calib={calib}&realtime=1") as camera:
        assert camera.read(1.0) is not None
        t0 = time.monotonic()
        assert camera.read(0.0) is None  # the next frame is 50 ms away
        got = [camera.read(1.0) for _ in range(4)]
        elapsed_s = time.monotonic() - t0
        assert all(f is not None for f in got)
        assert 0.17 < elapsed_s < 0.6
        assert camera.read(1.0) is None and camera.ended


def test_uvc_errors(tmp_path: Path) -> None:
    video, calib = tmp_path / "sbs.avi", tmp_path / "calib.json"
    write_side_by_side(video, 2, fps=25.0)
    ideal_calibration(W * 2, H).save(calib)
    with pytest.raises(CameraError, match=r"gives 320x100 frames, but the calibration .* 640x100"):
        open_camera(f"uvc://{video}?calib={calib}")
    with pytest.raises(CameraNotFound, match="does not exist"):
        open_camera(f"uvc://{tmp_path}/none.mp4?calib={calib}")
    with pytest.raises(CameraError, match=r"needs its calibration, add \?calib=FILE"):
        open_camera(f"uvc://{video}")


# ----- replay ----------------------------------------------------------------------------------------


def test_frame_folder_round_trip_with_a_broken_frame(tmp_path: Path) -> None:
    cal = StereoCalibration.from_rig(OAK_D)
    small = StereoCalibration(cal.intrinsics, cal.baseline_m, W, H)
    with FrameFolderWriter(tmp_path / "rec", small) as writer:
        for seq in range(6):
            writer.write(StereoFrame(100.0 + seq / 30, seq, pattern(seq, "left"), pattern(seq, "right")))
    (tmp_path / "rec" / "right" / "000003.png").write_bytes(b"not a png")
    with open_camera(f"replay://{tmp_path / 'rec'}") as camera:
        assert camera.calibration.baseline_m == small.baseline_m
        frames = list(camera)
        assert (camera.frames, camera.dropped, camera.ended) == (5, 1, True)
    assert [f.seq for f in frames] == [0, 1, 2, 4, 5]
    for f in frames:
        np.testing.assert_array_equal(f.left, pattern(f.seq, "left"))
        np.testing.assert_array_equal(f.right, pattern(f.seq, "right"))
        assert f.t_host_s == 100.0 + f.seq / 30
    with pytest.raises(CameraNotFound, match="is not a replay folder"):
        open_camera(f"replay://{tmp_path}")


def test_keypoint_replay(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    times = [1.0, 1.1, 1.05, 1.2]  # the third goes back in time: dropped
    records = [
        StereoKeypoints(t, rng.uniform(0, 640, (17, 2)), rng.uniform(0, 1, 17), rng.uniform(0, 640, (17, 2)),
                        rng.uniform(0, 1, 17))
        for t in times
    ]  # fmt: skip
    cal = ideal_calibration()
    save_keypoints(tmp_path / "kp.npz", records, cal)
    loaded, loaded_cal = load_keypoints(tmp_path / "kp.npz")
    assert loaded_cal is not None and loaded_cal.baseline_m == cal.baseline_m
    np.testing.assert_array_equal(loaded[1].xy_r_px, records[1].xy_r_px)
    with KeypointReplay(tmp_path / "kp.npz") as replay:
        got = list(replay)
        assert (replay.frames, replay.dropped) == (3, 1)
    assert [r.t_host_s for r in got] == [1.0, 1.1, 1.2]
    np.testing.assert_array_equal(got[2].conf_l, records[3].conf_l)

    bad = {"t_host_s": np.zeros(2), "xy_l_px": np.zeros((2, 17, 2)), "conf_l": np.zeros((2, 16))}
    np.savez(tmp_path / "bad.npz", xy_r_px=np.zeros((2, 17, 2)), conf_r=np.zeros((2, 17)), **bad)
    with pytest.raises(CameraError, match=r"conf_l has shape \(2, 16\)"):
        load_keypoints(tmp_path / "bad.npz")
    with pytest.raises(CameraError, match="must have shape"):
        StereoKeypoints(0.0, np.zeros((16, 2)), np.zeros(17), np.zeros((17, 2)), np.zeros(17))


# ----- depthai ---------------------------------------------------------------------------------------


def oak_handler() -> object:
    """A CalibrationHandler as an OAK-D's EEPROM holds it (1280x800 monos, CAM_B -> CAM_C = -7.5 cm)."""
    s = dai.CameraBoardSocket
    handler = dai.CalibrationHandler()
    handler.setCameraIntrinsics(s.CAM_B, [[880.0, 0, 642], [0, 880, 398], [0, 0, 1]], 1280, 800)
    handler.setCameraIntrinsics(s.CAM_C, [[884.0, 0, 634], [0, 884, 405], [0, 0, 1]], 1280, 800)
    handler.setDistortionCoefficients(s.CAM_B, [-0.02, 0.01] + [0.0] * 12)
    handler.setDistortionCoefficients(s.CAM_C, [-0.01, 0.005] + [0.0] * 12)
    rot = cv2.Rodrigues(np.radians([0.3, -0.5, 0.2]))[0]
    handler.setCameraExtrinsics(s.CAM_B, s.CAM_C, rot.tolist(), [-7.52, 0.03, -0.02], [-7.5, 0.0, 0.0])
    handler.setStereoLeft(s.CAM_B, np.eye(3).tolist())
    handler.setStereoRight(s.CAM_C, np.eye(3).tolist())
    return dai.CalibrationHandler.fromJson(handler.eepromToJson())  # as read back from a device's JSON


def test_calibration_from_a_depthai_handler() -> None:
    handler = oak_handler()
    cal = depthai_source.calibration_from_handler(handler, (640, 400))
    assert cal.raw is not None
    np.testing.assert_allclose(cal.raw.intrinsics_l, [[440, 0, 321], [0, 440, 199], [0, 0, 1]], atol=1e-3)
    np.testing.assert_allclose(cal.raw.t_right_from_left_m, [-0.0752, 0.0003, -0.0002], atol=1e-6)
    device_baseline_m = handler.getBaselineDistance(
        dai.CameraBoardSocket.CAM_C,
        dai.CameraBoardSocket.CAM_B,
        useSpecTranslation=False,
        unit=dai.LengthUnit.METER,
    )
    assert abs(cal.baseline_m - device_baseline_m) < 1e-6
    assert cal.extra["device_baseline_m"] == pytest.approx(device_baseline_m, abs=1e-6)
    assert cal.size_px == (640, 400)
    json.dumps(cal.to_json())  # JSON-able

    empty = dai.CalibrationHandler()
    with pytest.raises(CalibrationError, match="no usable CAM_B/CAM_C|links no CAM_B"):
        depthai_source.calibration_from_handler(empty, (640, 400))


def write_mono_videos(tmp_path: Path, n_frames: int) -> tuple[Path, Path]:
    paths = []
    for side in ("left", "right"):
        path = tmp_path / f"{side}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (W, H), False)
        assert writer.isOpened()
        for seq in range(n_frames):
            writer.write(pattern(seq, side))
        writer.release()
        paths.append(path)
    return paths[0], paths[1]


def test_depthai_host_replay_through_sync_and_the_device_frame_path(tmp_path: Path) -> None:
    n_frames = 20
    left_video, right_video = write_mono_videos(tmp_path, n_frames)
    t_before_s = time.monotonic()
    camera = depthai_source.open_depthai_replay(left_video, right_video, ideal_calibration(), fps=30.0)
    with camera:
        frames = list(camera)
        assert camera.ended and camera.read(0.1) is None
    # A loaded host drops some (the queue keeps 2 groups, as live); the accounting below must still hold.
    assert camera.frames == len(frames) >= n_frames // 2
    seqs = [f.seq for f in frames]
    assert seqs == sorted(set(seqs))
    # Every gap in the sequence after the first delivered frame is a counted drop.
    assert camera.dropped == seqs[-1] - seqs[0] + 1 - len(frames)
    for f in frames:
        assert f.left.shape == (H, W) and f.left.dtype == np.uint8
        # MJPG is lossy: compare loosely, but tightly enough that another frame or a swap would fail.
        assert np.abs(f.left.astype(int) - pattern(f.seq, "left")).mean() < 2.0
        assert np.abs(f.right.astype(int) - pattern(f.seq, "right")).mean() < 2.0
    t_host_s = np.array([f.t_host_s for f in frames])
    assert np.all(np.diff(t_host_s) > 0)
    assert t_before_s - 1.0 < t_host_s[0] and t_host_s[-1] <= time.monotonic()  # the host's monotonic clock


def test_oakd_absent_is_reported_fast() -> None:
    if dai.Device.getAllAvailableDevices():
        pytest.skip("an OAK device is attached: the absent-device path cannot be exercised")
    t0 = time.monotonic()
    with pytest.raises(CameraNotFound, match="no OAK device found; no depthai device is attached"):
        open_camera("oakd://")
    with pytest.raises(CameraNotFound, match="OAK device 14442C10D13EABCE00 not found"):
        open_camera("oakd://14442C10D13EABCE00")
    assert time.monotonic() - t0 < 6.0  # a bare dai.Device() takes about 11 s to give up


def test_cli_camera_info_on_a_replay_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from edge import cli_camera

    with FrameFolderWriter(tmp_path / "rec", ideal_calibration()) as writer:
        writer.write(StereoFrame(5.0, 7, pattern(7, "left"), pattern(7, "right")))
    parser = argparse.ArgumentParser(prog="sipose")
    cli_camera.register(parser.add_subparsers(dest="group"))
    args = parser.parse_args(["camera", "info", f"replay://{tmp_path / 'rec'}"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "baseline: 75.00 mm" in out and "intrinsics: fx 120.00" in out
    assert "first frame: seq 7, t_host_s 5.000, left (100, 160) uint8" in out
