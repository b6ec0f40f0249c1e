"""`sipose run` on simulated devices: pod-sim processes and recorded keypoints through the run's own code
path (camera thread, self-calibration, stored calibration, UDP and VMC sinks)."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from edge import cli_run
from edge.camera.replay import save_keypoints
from edge.camera.source import StereoCalibration, StereoKeypoints
from edge.demo import CLOCK_PPM, SEED, _truncate
from edge.demo_clip import load_demo_clip
from edge.pods.simulator import SimPod, default_location, default_serial
from edge.synth.imu import write_raw_csv
from edge.synth.scene import build_scene


def test_config_errors_are_clear(tmp_path: Path) -> None:
    bad = tmp_path / "run.json"
    bad.write_text('{"subjet": "x"}')
    with pytest.raises(cli_run.RunConfigError, match="unknown keys"):
        cli_run.RunConfig.load(bad)
    bad.write_text("{not json")
    with pytest.raises(cli_run.RunConfigError, match="cannot read"):
        cli_run.RunConfig.load(bad)
    bad.write_text('{"reference_s": 0.1}')
    with pytest.raises(cli_run.RunConfigError, match="reference_s"):
        cli_run.RunConfig.load(bad)


def test_run_calibrates_itself_and_streams(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SIPOSE_STATE_DIR", str(tmp_path / "state"))
    scene = build_scene(_truncate(load_demo_clip(), 4.0), np.random.default_rng(SEED))
    boot_ns = time.monotonic_ns() + 2_000_000_000
    boot_s = boot_ns * 1e-9
    obs = scene.obs
    records = [
        StereoKeypoints(boot_s + float(t), obs.p2d_l_px[k], obs.conf_l[k], obs.p2d_r_px[k], obs.conf_r[k])
        for k, t in enumerate(scene.t_s)
    ]
    save_keypoints(tmp_path / "kp.npz", records, StereoCalibration.from_rig(scene.rig))
    sims = []
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    try:
        for i, ppm in enumerate(CLOCK_PPM):
            csv = write_raw_csv(tmp_path / f"raw-{i}.csv", *scene.streams.raws[i])
            sims.append(SimPod(default_serial(i), default_location(i), motion=csv, clock_ppm=ppm,
                               boot_at_ns=boot_ns).start())  # fmt: skip
        _, ref1 = scene.window("reference")  # the pods attach just after their boot
        config = cli_run.RunConfig(
            subject="sim", pods={"urls": [s.url for s in sims], "scan_usb": False},
            camera=f"keypoints://{tmp_path / 'kp.npz'}?clock=recorded", reference_s=ref1 - 0.5,
            udp=f"127.0.0.1:{rx.getsockname()[1]}", vmc="127.0.0.1:39539",
            seconds=float(scene.t_s[-1]) + 1.0,
        )  # fmt: skip
        result = cli_run.run(config, threading.Event())
    finally:
        for sim in sims:
            sim.stop()
    assert result["calibrated"], result
    assert result["pipeline"]["poses"] > 100 and result["camera_frames"] >= 0.9 * len(records)
    assert (tmp_path / "state" / "calibrations" / "sim.json").is_file()
    datagrams = 0
    try:
        while True:
            rx.recv(2048)
            datagrams += 1
    except TimeoutError:
        pass
    rx.close()
    assert datagrams > 100
    json.dumps(result)
