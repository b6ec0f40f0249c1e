"""The live pipeline's tick (edge.pipeline) with a real exported model, calibration and UDP sink."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from edge.body.rotations import matrix_to_quat
from edge.body.sensor_sites import ROT_ZUP_FROM_YUP
from edge.body.shape import MEAN_BODY
from edge.calibration.store import Calibration
from edge.fusion.inference import FusionModel
from edge.fusion.step import FusionPipeline
from edge.output.pose import PoseFlags
from edge.output.udp import UdpPoseSender, decode_pose
from edge.perception.stage import LiftedKeypoints
from edge.pipeline import SITE_LOCATIONS, KeypointMailbox, Pipeline, PipelineSettings
from edge.pods.manager import TickSample
from edge.pods.resample import Resampled

pytest.importorskip("torch")

from fusionkit import export_tiny_model  # noqa: E402

T0 = 100.0  # tick times of the mailbox test (any clock)


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> FusionModel:
    folder = tmp_path_factory.mktemp("models")
    export_tiny_model(folder, "tiny", use_shape=True, seed=0)
    return FusionModel.load("tiny", precision="int8", model_dir=folder)


def calibration() -> Calibration:
    eye = np.tile(np.eye(3), (6, 1, 1))
    return Calibration(
        subject="t", rot_model_from_imu=np.tile(ROT_ZUP_FROM_YUP.T, (6, 1, 1)), rot_sensor_from_bone=eye,
        rot_camera_from_world=np.diag([-1.0, -1.0, 1.0]), t_camera_from_world_m=np.array([0, 1, 3.0]),
        bone_lengths_m=MEAN_BODY.bone_lengths_m, heading_source="reference",
    )  # fmt: skip


def ticks(t_s: float, arrived_s: float, valid: bool = True, skip: int | None = None) -> dict:
    quat = matrix_to_quat(ROT_ZUP_FROM_YUP)  # upright segments in a Z-up pod world
    out = {}
    for i, location in enumerate(SITE_LOCATIONS):
        if i == skip:
            continue
        ok = np.array([valid])
        q = np.where(ok[:, None], quat[None], np.nan)
        resampled = Resampled(np.array([t_s]), q, np.zeros((1, 3)), np.zeros((1, 3)), ok)
        out[location] = TickSample(resampled, arrived_s)
    return out


def keypoints(t_s: float) -> LiftedKeypoints:
    rng = np.random.default_rng(0)
    p_c = np.array([0.0, 0.0, 3.0]) + rng.normal(0, 0.3, (17, 3))
    p_c[11], p_c[12] = [0.1, 0.0, 3.0], [-0.1, 0.0, 3.0]
    return LiftedKeypoints(t_s, p_c, p_c - p_c[[11, 12]].mean(0), np.full(17, 0.9))


def test_tick_outputs_counts_and_the_camera_flag(model: FusionModel) -> None:
    t0 = time.monotonic() - 1.0  # a second ago: every input below has arrived by now (host clock)
    udp_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp_rx.bind(("127.0.0.1", 0))
    udp_rx.settimeout(2.0)
    sender = UdpPoseSender(f"127.0.0.1:{udp_rx.getsockname()[1]}")

    class Broken:
        def send(self, frame: object) -> None:
            raise OSError("disk gone")

    pipe = Pipeline(calibration(), FusionPipeline(model, MEAN_BODY), PipelineSettings(), [sender, Broken()])
    # a pod never seen: nothing to fuse yet
    assert pipe.step(t0, ticks(t0, t0 + 0.004, skip=2)) is None
    assert pipe.counters.not_ready == 1
    # all pods, fresh keypoints
    pose = pipe.step(t0 + 1 / 60, ticks(t0 + 1 / 60, t0 + 0.020), keypoints(t0 + 1 / 60), t0 + 0.021)
    assert pose is not None and not pose.camera_dropout and pose.seq == 0
    assert pose.rot_local.shape == (24, 3, 3) and np.all(np.isfinite(pose.root_pos_m))
    assert pose.confidence == pytest.approx(0.9)
    # latency from the last input's arrival (0.021) to now: positive and finite
    assert 0.0 < pose.latency_ms < 60_000.0
    received = decode_pose(udp_rx.recv(2048))
    assert received.seq == 0 and np.allclose(received.root_pos_m, pose.root_pos_m, atol=1e-5)
    assert pipe.counters.sink_errors == 1  # the broken sink is counted, the UDP one still got it
    # stale keypoints (captured 0.2 s before the tick) are a camera dropout; a pod held from its last value
    t = t0 + 2 / 60
    pose = pipe.step(t, ticks(t, t + 0.004, skip=4), keypoints(t - 0.2), t)
    assert pose is not None and pose.flags & PoseFlags.CAMERA_DROPOUT and pose.confidence == 0.0
    assert pipe.counters.imu_held == 2  # the never-seen pod of tick 0, the skipped pod now
    assert pipe.counters.camera_ticks == 1 and pipe.counters.camera_missing_ticks == 1
    assert pipe.counters.poses == 2 and pipe.counters.ticks == 3
    sender.close()
    udp_rx.close()


def test_mailbox_attaches_the_frame_of_the_tick_and_counts_unused_drops() -> None:
    box = KeypointMailbox(keep_s=0.05, max_rate_hz=60.0)  # keeps 3 frames
    settings = PipelineSettings()
    assert box.for_tick(T0, settings) == (None, None)
    for k in range(3):
        box.put(keypoints(T0 + k / 60), arrived_s=T0 + k / 60 + 0.004)
    kp, arrived = box.for_tick(T0 + 1 / 60, settings)  # a late tick finds its own frame, not the newest
    assert kp is not None and kp.t_capture_s == pytest.approx(T0 + 1 / 60)
    assert arrived == pytest.approx(T0 + 1 / 60 + 0.004)
    box.put(keypoints(T0 + 3 / 60))  # frame 0 falls out unused
    box.put(keypoints(T0 + 4 / 60))  # frame 1 falls out, but it was used
    assert box.received == 5 and box.dropped_unused == 1
    assert box.for_tick(T0 + 10.0, settings) == (None, None)


def test_step_many_gives_the_poses_of_step_in_turn(model: FusionModel) -> None:
    """`sipose replay` steps many ticks at once: the same poses and counters as one step at a time, across
    a pod never seen, held pods, fresh and stale keypoints."""
    rng = np.random.default_rng(3)
    t0 = 50.0
    tick_times = [t0 + k / 60 for k in range(40)]
    pods = [
        ticks(t, t, skip=(2 if k == 0 else (4 if k % 7 == 3 else None))) for k, t in enumerate(tick_times)
    ]
    for tick in pods:  # some motion, so the model state matters
        for sample in tick.values():
            sample.resampled.acc_world_mps2[:] = rng.normal(0, 1, (1, 3))
    kps = [keypoints(t if k % 5 else t - 0.2) for k, t in enumerate(tick_times)]
    one = Pipeline(calibration(), FusionPipeline(model, MEAN_BODY), PipelineSettings())
    one.fusion.reset()
    stepped = [one.step(t, p, kp) for t, p, kp in zip(tick_times, pods, kps, strict=True)]
    many = Pipeline(calibration(), FusionPipeline(model, MEAN_BODY), PipelineSettings())
    many.fusion.reset()
    batched = many.step_many(tick_times[:15], pods[:15], kps[:15]) + many.step_many(
        tick_times[15:], pods[15:], kps[15:]
    )
    assert [p is None for p in stepped] == [p is None for p in batched] == [True] + [False] * 39
    for a, b in zip(stepped[1:], batched[1:], strict=True):
        assert a.seq == b.seq and a.flags == b.flags and a.confidence == b.confidence
        np.testing.assert_allclose(a.rot_local, b.rot_local, atol=1e-9)
        np.testing.assert_allclose(a.root_pos_m, b.root_pos_m, atol=1e-9)
        np.testing.assert_allclose(a.root_vel_mps, b.root_vel_mps, atol=1e-9)
    assert one.counters == many.counters
