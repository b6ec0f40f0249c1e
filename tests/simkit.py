"""A simulated kit for the tests of the live loop (`sipose run`, `sipose service`): six real pod-sim
processes replaying the demo clip's IMU streams, and the clip's 2D keypoints saved as a keypoints:// file,
both on one host-time axis that starts `boot_delay_s` from now."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.camera.replay import save_keypoints
from edge.camera.source import StereoCalibration, StereoKeypoints
from edge.demo import CLOCK_PPM, SEED, _truncate
from edge.demo_clip import load_demo_clip
from edge.pods.simulator import SimPod, default_location, default_serial
from edge.synth.imu import write_raw_csv
from edge.synth.scene import Scene, build_scene


@dataclass
class SimKit:
    scene: Scene
    sims: list[SimPod]
    boot_s: float  # host time (time.monotonic) at which the pods boot and the clip starts
    keypoints_path: Path
    n_keypoint_frames: int

    @property
    def pod_urls(self) -> list[str]:
        return [sim.url for sim in self.sims]


@contextmanager
def sim_kit(
    folder: Path, seconds: float, boot_delay_s: float, drop_link_mid_clip: int | None = None
) -> Iterator[SimKit]:
    """The kit on `seconds` of the demo clip; pod `drop_link_mid_clip`'s link drops once, half-way through
    the clip (counted from when the host connects, about the boot), and re-attaches."""
    scene = build_scene(_truncate(load_demo_clip(), seconds), np.random.default_rng(SEED))
    boot_ns = time.monotonic_ns() + int(boot_delay_s * 1e9)
    boot_s = boot_ns * 1e-9
    obs = scene.obs
    records = [
        StereoKeypoints(boot_s + float(t), obs.p2d_l_px[k], obs.conf_l[k], obs.p2d_r_px[k], obs.conf_r[k])
        for k, t in enumerate(scene.t_s)
    ]
    keypoints_path = folder / "kp.npz"
    save_keypoints(keypoints_path, records, StereoCalibration.from_rig(scene.rig))
    sims: list[SimPod] = []
    try:
        for i, ppm in enumerate(CLOCK_PPM):
            csv = write_raw_csv(folder / f"raw-{i}.csv", *scene.streams.raws[i])
            clip0_s, clip1_s = scene.window("clip")
            drop = clip0_s + 0.5 * (clip1_s - clip0_s) if i == drop_link_mid_clip else None
            sims.append(SimPod(default_serial(i), default_location(i), motion=csv, clock_ppm=ppm,
                               boot_at_ns=boot_ns, disconnect_after_s=drop).start())  # fmt: skip
        yield SimKit(scene, sims, boot_s, keypoints_path, len(records))
    finally:
        for sim in sims:
            sim.stop()
