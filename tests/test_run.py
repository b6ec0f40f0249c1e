"""`sipose run` on simulated devices: pod-sim processes and recorded keypoints through the run's own code
path (camera thread, self-calibration, stored calibration, UDP and VMC sinks)."""

from __future__ import annotations

import json
import socket
import threading
from pathlib import Path

import pytest
from simkit import sim_kit  # the tests folder is on sys.path

from edge import cli_run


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
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    with sim_kit(tmp_path, seconds=4.0, boot_delay_s=2.0) as kit:
        _, ref1 = kit.scene.window("reference")  # the pods attach just after their boot
        config = cli_run.RunConfig(
            subject="sim", pods={"urls": kit.pod_urls, "scan_usb": False},
            camera=f"keypoints://{kit.keypoints_path}?clock=recorded", reference_s=ref1 - 0.5,
            udp=f"127.0.0.1:{rx.getsockname()[1]}", vmc="127.0.0.1:39539",
            seconds=float(kit.scene.t_s[-1]) + 1.0,
        )  # fmt: skip
        result = cli_run.run(config, threading.Event())
    assert result["calibrated"], result
    assert result["pipeline"]["poses"] > 100 and result["camera_frames"] >= 0.9 * kit.n_keypoint_frames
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
