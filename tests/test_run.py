"""`sipose run` on simulated devices: pod-sim processes and recorded keypoints through the run's own code
path (camera thread, self-calibration, stored calibration, UDP and VMC sinks)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from simkit import sim_kit  # the tests folder is on sys.path

from edge import cli_run
from edge.runner import TickCpu, TickCpuError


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
    if len(os.sched_getaffinity(0)) >= 2:
        bad.write_text('{"tick_cpu": 4096}')
        with pytest.raises(cli_run.RunConfigError, match="tick_cpu"):
            cli_run.RunConfig.load(bad)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="pinning needs two CPUs")
def test_the_tick_thread_gets_a_cpu_of_its_own() -> None:
    """What starts inside TickCpu runs on the other CPUs (a thread, and a real child process); the pinned
    thread runs on the tick CPU alone; leaving gives the calling thread every CPU back."""
    allowed = os.sched_getaffinity(0)
    seen: dict[str, set[int]] = {}
    with TickCpu("auto") as cpus:
        assert cpus.cpu == max(allowed)
        helper = threading.Thread(target=lambda: seen.update(helper=os.sched_getaffinity(0)))
        helper.start()
        child = subprocess.run(
            [sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        cpus.pin_tick_thread()
        seen["tick"] = os.sched_getaffinity(0)
        helper.join()
    assert seen["helper"] == allowed - {cpus.cpu}
    assert json.loads(child.stdout) == sorted(allowed - {cpus.cpu})
    assert seen["tick"] == {cpus.cpu}
    assert os.sched_getaffinity(0) == allowed
    with TickCpu(None) as none:
        none.pin_tick_thread()
        assert none.cpu is None and os.sched_getaffinity(0) == allowed
    with pytest.raises(TickCpuError, match="tick_cpu"):
        TickCpu(max(allowed) + 1)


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
