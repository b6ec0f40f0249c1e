"""Luxonis OAK-D through depthai 3.x: the two mono cameras, synced, rectified on the host.

    oakd://[MXID][?fps=60&size=1280x800]     MXID: the device id (`sipose camera info oakd://` shows
                                             it); empty: the first device found

Pipeline: Camera(CAM_B, the left mono) and Camera(CAM_C, the right mono) -> GRAY8 outputs -> a Sync node
on the host -> one small non-blocking queue. The frames are rectified on the host with the remap tables
built from the device's own calibration (CalibrationHandler: per-camera intrinsics at the output size,
distortion, the CAM_B -> CAM_C extrinsics), so the rectified K and baseline are known exactly, the same
way the UVC path does it; StereoDepth's rectified outputs would leave their K implicit.

The same frame conversion serves a host-only pipeline (`open_depthai_replay`: dai.Pipeline(False) with
two ReplayVideo nodes), which is how it is tested without a device and how depthai recordings re-run.

Timestamps: ImgFrame.getTimestamp() is the capture time already mapped by depthai onto the host's
steady clock, which on Linux is CLOCK_MONOTONIC, i.e. time.monotonic(), the pods' host clock.
Drops: the queue keeps `QUEUE_FRAMES` groups and discards older ones; the gaps in the frames' sequence
numbers count them.

Discovery: an absent device is reported after about `DISCOVERY_TIMEOUT_S` (plus depthai's own ~1 s
scan) by searching with an explicit timeout, instead of the ~11 s of a bare dai.Device(). The
environment variable DEPTHAI_SEARCH_TIMEOUT (ms) is left alone: depthai also uses it to wait for a
device that re-enumerates while it boots.
"""

from __future__ import annotations

import datetime
import time
from pathlib import Path
from typing import Any

import numpy as np

from edge.camera.source import (
    DEFAULT_DEPTH_RANGE_M,
    CalibrationError,
    CameraConfig,
    CameraError,
    CameraNotFound,
    CameraSource,
    Rectifier,
    StereoCalibration,
    StereoFrame,
    rectify_raw_pair,
)

DEFAULT_FPS = 60.0
DEFAULT_SIZE_PX = (1280, 800)  # the OV9282 mono sensors' full resolution
DISCOVERY_TIMEOUT_S = 0.5
QUEUE_FRAMES = 2
LEFT, RIGHT = "left", "right"  # the Sync node's input names


def _dai() -> Any:
    try:
        import depthai
    except ImportError:
        raise CameraError("oakd:// needs the depthai package (pip install 'depthai>=3,<4')") from None
    return depthai


def calibration_from_handler(
    handler: Any,
    size_px: tuple[int, int],
    depth_range_m: tuple[float, float] = DEFAULT_DEPTH_RANGE_M,
    alpha: float = 0.0,
    name: str = "oak-d",
) -> StereoCalibration:
    """The rectified calibration of the CAM_B (left) / CAM_C (right) pair of a dai.CalibrationHandler,
    for outputs of `size_px` (W, H). CalibrationError when the handler lacks the pair or uses a lens
    model other than OpenCV's perspective one."""
    dai = _dai()
    left, right = dai.CameraBoardSocket.CAM_B, dai.CameraBoardSocket.CAM_C
    width_px, height_px = size_px
    try:
        if handler.getDistortionModel(left) != dai.CameraModel.Perspective:
            raise CalibrationError(
                f"the left camera uses the {handler.getDistortionModel(left)} lens model; only "
                "Perspective is supported"
            )
        k_l = np.array(handler.getCameraIntrinsics(left, width_px, height_px))
        k_r = np.array(handler.getCameraIntrinsics(right, width_px, height_px))
        d_l = np.array(handler.getDistortionCoefficients(left))
        d_r = np.array(handler.getDistortionCoefficients(right))
        # getCameraExtrinsics(src, dst) is dst_T_src: p_right = R p_left + T, OpenCV's stereoCalibrate R, T.
        right_from_left = np.array(handler.getCameraExtrinsics(left, right, False, dai.LengthUnit.METER))
        baseline_m = handler.getBaselineDistance(
            right, left, useSpecTranslation=False, unit=dai.LengthUnit.METER
        )
    except RuntimeError as exc:
        raise CalibrationError(
            f"the device calibration has no usable CAM_B/CAM_C stereo pair: {exc}"
        ) from None
    if right_from_left.shape != (4, 4):
        raise CalibrationError(
            f"the device calibration links no CAM_B -> CAM_C extrinsics ({right_from_left.shape})"
        )
    return rectify_raw_pair(
        k_l, d_l, k_r, d_r, right_from_left[:3, :3], right_from_left[:3, 3], size_px,
        depth_range_m=depth_range_m, alpha=alpha, name=name,
        extra={"device_baseline_m": round(float(baseline_m), 6)},
    )  # fmt: skip


def frame_from_group(group: Any) -> tuple[float, int, np.ndarray, np.ndarray]:
    """(t_host_s, seq, left, right) of a Sync node's MessageGroup with ImgFrames "left" and "right".

    The pair's time is the mean of the two captures (hardware-synced on the OAK-D, so within a ms)."""
    left, right = group[LEFT], group[RIGHT]
    t_host_s = 0.5 * (left.getTimestamp().total_seconds() + right.getTimestamp().total_seconds())
    return t_host_s, int(left.getSequenceNum()), left.getCvFrame(), right.getCvFrame()


def link_stereo_sync(pipeline: Any, left_out: Any, right_out: Any, fps: float) -> Any:
    """A host Sync node pairing `left_out` and `right_out`; returns its output queue (small, non-blocking)."""
    dai = _dai()
    sync = pipeline.create(dai.node.Sync)
    sync.setRunOnHost(True)
    # Half a frame period: the two captures of one pair are far closer, the next pair is a period away.
    sync.setSyncThreshold(datetime.timedelta(seconds=0.5 / fps))
    left_out.link(sync.inputs[LEFT])
    right_out.link(sync.inputs[RIGHT])
    return sync.out.createOutputQueue(maxSize=QUEUE_FRAMES, blocking=False)


class DepthaiSource(CameraSource):
    """Frames from a running depthai pipeline's stereo Sync queue, rectified on the host.

    `finite`: a replay pipeline, whose closed queue means the end; on a device it means the device is gone.
    """

    def __init__(
        self, url: str, calibration: StereoCalibration, pipeline: Any, queue: Any, finite: bool = False
    ) -> None:
        super().__init__(url, calibration)
        self._pipeline = pipeline
        self._queue = queue
        self._finite = finite
        self._rectifier = Rectifier(calibration)
        self._last_seq: int | None = None

    def _read(self, timeout_s: float) -> StereoFrame | None:
        dai = _dai()
        deadline_s = time.monotonic() + timeout_s
        while True:
            remaining_s = max(0.0, deadline_s - time.monotonic())
            try:
                group = self._queue.get(datetime.timedelta(seconds=remaining_s))
            except dai.MessageQueue.QueueException:
                if self._finite:
                    self._ended = True
                    return None
                raise CameraError(
                    f"camera {self.url}: the device stopped delivering frames (disconnected?)"
                ) from None
            if group is None:
                return None
            t_host_s, seq, left, right = frame_from_group(group)
            if self._last_seq is not None and seq > self._last_seq + 1:
                self._dropped += seq - self._last_seq - 1
            self._last_seq = seq
            try:
                left, right = self._rectifier.rectify(left, right)
            except CameraError:
                self._dropped += 1
                continue
            return StereoFrame(t_host_s=t_host_s, seq=seq, left=left, right=right)

    def _close(self) -> None:
        try:
            self._pipeline.stop()
        except RuntimeError:
            pass  # already stopped with its device


def open_depthai_replay(
    left_video: str | Path, right_video: str | Path, calibration: StereoCalibration, fps: float = 30.0
) -> DepthaiSource:
    """A host-only depthai pipeline replaying two mono videos (left, right) through the OAK-D's Sync and
    frame path; the videos hold raw frames of the calibrated size, rectified like the device's."""
    dai = _dai()
    for path in (left_video, right_video):
        if not Path(path).is_file():
            raise CameraNotFound(f"depthai replay: video {path} does not exist")
    pipeline = dai.Pipeline(False)
    outputs = []
    for path in (left_video, right_video):
        replay = pipeline.create(dai.node.ReplayVideo)
        replay.setReplayVideoFile(Path(path))
        replay.setOutFrameType(dai.ImgFrame.Type.GRAY8)
        replay.setLoop(False)
        replay.setFps(fps)
        outputs.append(replay.out)
    queue = link_stereo_sync(pipeline, outputs[0], outputs[1], fps)
    pipeline.start()
    url = f"depthai-replay://{left_video},{right_video}"
    return DepthaiSource(url, calibration, pipeline, queue, finite=True)


def find_device(device_id: str, timeout_s: float = DISCOVERY_TIMEOUT_S) -> Any:
    """The dai.DeviceInfo of `device_id` (or of any device when empty); CameraNotFound, quickly, if none."""
    dai = _dai()
    if device_id:
        found, info = dai.Device.getDeviceById(device_id)
    else:
        found, info = dai.Device.getAnyAvailableDevice(datetime.timedelta(seconds=timeout_s))
    if not found:
        others = [d.getDeviceId() for d in dai.Device.getAllAvailableDevices()]
        wanted = f"OAK device {device_id} not found" if device_id else "no OAK device found"
        seen = (
            f"devices present: {', '.join(others)}" if others else "no depthai device is attached (check USB)"
        )
        raise CameraNotFound(f"{wanted}; {seen}")
    return info


def open_oakd(config: CameraConfig) -> DepthaiSource:
    """Open an oakd:// URL (see the module header)."""
    dai = _dai()
    fps = config.fps or DEFAULT_FPS
    size_px = config.size_px or DEFAULT_SIZE_PX
    info = find_device(config.target)
    try:
        device = dai.Device(info)
        calibration = calibration_from_handler(
            device.readCalibration(), size_px, name=f"oak-d {device.getDeviceId()}"
        )
        pipeline = dai.Pipeline(device)
        outputs = []
        for socket in (dai.CameraBoardSocket.CAM_B, dai.CameraBoardSocket.CAM_C):
            camera = pipeline.create(dai.node.Camera).build(socket, sensorFps=fps)
            outputs.append(camera.requestOutput(size_px, dai.ImgFrame.Type.GRAY8, fps=fps))
        queue = link_stereo_sync(pipeline, outputs[0], outputs[1], fps)
        pipeline.start()
    except RuntimeError as exc:
        raise CameraError(f"camera {config.url}: depthai failed: {exc}") from None
    return DepthaiSource(config.url, calibration, pipeline, queue)
