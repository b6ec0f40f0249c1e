"""`sipose kit flash` (issue 6) as a real subprocess against real pod-sim processes, plus `which_pod_moves`.

Which pod "the user" picks up is scripted in each simulator's `--motion` CSV: lying still, then waving
(a 2 Hz, 4 rad/s swing about x) from a given time on, to the end of the file. The CSV clock is the IMU
chip's own time since the simulator started, which (as on a real pod, whose IMU stays powered through the
RP2's bootloader) runs on across the reflash; the wave times leave room for the flashing before them. A
pod keeps waving once assigned; the kit ignores pods it has assigned.

Identify (LED blink) is checked through the pod's own samples: the kit prints "(LED blinking)" only once
the samples of that serial carry SampleFlags.IDENTIFYING (pod-sim logs no identify command).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edge.paths import FIRMWARE_DIR
from edge.pods.client import PodClient
from edge.pods.kit import DOMINANCE_RATIO, MOVING_MEAN_GYRO_RPS, which_pod_moves
from edge.pods.protocol import BodyLocation, InfoReport
from edge.pods.simulator import SimPod
from edge.pods.transport import open_pod
from edge.uf2 import read_uf2

CLI_TIMEOUT_S = 50
OLD_VERSION = "0.0.9"
GRAVITY_MPS2 = 9.80665
WAVE_AMPLITUDE_RPS = 4.0
WAVE_FREQUENCY_HZ = 2.0


def real_image() -> Path:
    path = FIRMWARE_DIR / "target" / "uf2" / "pod-fw-rp2350.uf2"
    if not path.exists():
        pytest.fail(f"{path} is missing: run firmware/build.sh first (it builds both firmware images)")
    return path


def wave_csv(path: Path, wave_from_s: float | None, duration_s: float = 60.0, rate_hz: float = 50.0) -> Path:
    """A raw motion file (pod-sim's CSV): still and level, then waving from `wave_from_s` to the end."""
    rows = ["t_s,gx_rps,gy_rps,gz_rps,ax_mps2,ay_mps2,az_mps2", f"0,0,0,0,0,0,{GRAVITY_MPS2}"]
    start_s = duration_s if wave_from_s is None else wave_from_s
    for i in range(round((duration_s + 1 - start_s) * rate_hz)):
        t_s = start_s + i / rate_hz
        gx_rps = WAVE_AMPLITUDE_RPS * math.sin(2 * math.pi * WAVE_FREQUENCY_HZ * (t_s - start_s))
        rows.append(f"{t_s:.4f},{gx_rps:.5f},0,0,0,0,{GRAVITY_MPS2}")
    path.write_text("\n".join(rows) + "\n")
    return path


def start_kit(state_dir: Path, *args: str) -> subprocess.Popen[str]:
    """`sipose kit flash ARGS` started (stdin, stdout and stderr piped); `finish` collects it."""
    env = {**os.environ, "SIPOSE_STATE_DIR": str(state_dir)}
    command = [sys.executable, "-m", "edge.cli", "kit", "flash", *args]
    pipe = subprocess.PIPE
    return subprocess.Popen(command, env=env, stdin=pipe, stdout=pipe, stderr=pipe, text=True)


def finish(process: subprocess.Popen[str], stdin: str = "") -> subprocess.CompletedProcess[str]:
    try:
        stdout, stderr = process.communicate(stdin, timeout=CLI_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        stdout, stderr = process.communicate()
        pytest.fail(f"sipose kit flash ran over {CLI_TIMEOUT_S} s:\n{stdout}\n{stderr}")
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


def kit(state_dir: Path, *args: str, stdin: str = "") -> subprocess.CompletedProcess[str]:
    return finish(start_kit(state_dir, *args), stdin)


def info_at(url: str) -> InfoReport:
    with open_pod(url) as transport:
        return PodClient(transport).info()


def saved_locations(state_dir: Path) -> dict[str, str]:
    return json.loads((state_dir / "pods.json").read_text())["pods"]


def url_args(sims: list[SimPod]) -> list[str]:
    return [arg for sim in sims for arg in ("--url", sim.url)]


# --- the whole flow ------------------------------------------------------------------------------------


def test_flash_three_pods_then_assign_each_by_waving_it(tmp_path: Path) -> None:
    image = real_image()
    version = read_uf2(image).firmware_version
    assert version is not None and ".".join(map(str, version)) != OLD_VERSION
    # Seconds after its reflash at which each pod starts to wave: B03 first, then B01, then B02, so the
    # assignment order differs from the serial (= flash) order. Pods are reflashed ~0.8 s apart.
    wave_from_s = {"5350000000000B01": 14.0, "5350000000000B02": 18.0, "5350000000000B03": 10.0}
    expected = {"5350000000000B03": "pelvis", "5350000000000B01": "head", "5350000000000B02": "left_forearm"}
    sims, mounts = [], []
    try:
        for serial, start_s in wave_from_s.items():
            drive = tmp_path / f"drive-{serial}"
            drive.mkdir()
            mounts += ["--mount", str(drive)]
            motion = wave_csv(tmp_path / f"{serial}.csv", start_s)
            sims.append(SimPod(serial, bootloader_dir=drive, fw_version=OLD_VERSION, motion=motion).start())
        args = [str(image), *url_args(sims), "--no-usb", *mounts, "--timeout", "10", "--wave-timeout", "30"]
        result = kit(tmp_path, *args, stdin="y\ny\ny\n")
        assert result.returncode == 0, (result.stdout, result.stderr)
        dotted = ".".join(map(str, version))
        for sim in sims:
            assert f"pod {sim.serial}: {OLD_VERSION} -> {dotted} ok" in result.stdout
            info = info_at(sim.url)
            assert tuple(info.fw_version) == version
            # The location reached the pod itself (and was saved in its flash record).
            assert info.body_location is BodyLocation.parse(expected[sim.serial])
        assert saved_locations(tmp_path) == expected
        prompts = [line for line in result.stdout.splitlines() if "? [Y/n/s(kip)]" in line]
        assert len(prompts) == 3, result.stdout
        assert "pod 5350000000000B03 (LED blinking): PELVIS?" in prompts[0]
        assert "pod 5350000000000B01 (LED blinking): HEAD?" in prompts[1]
        assert "pod 5350000000000B02 (LED blinking): LEFT FOREARM?" in prompts[2]
        assert "RIGHT FOREARM: no pod left to assign" in result.stdout
    finally:
        for sim in sims:
            sim.stop()


def test_assign_only_with_no_skip_and_input_ending(tmp_path: Path) -> None:
    """'n' rejects a pod for this location, 's' skips a location, EOF stops and keeps what was confirmed;
    the pod that had the location before (on its flash and in pods.json) loses it."""
    (tmp_path / "pods.json").write_text(json.dumps({"version": 1, "pods": {"5350000000000C02": "pelvis"}}))
    # C02 waves first (rejected for the pelvis, then skipped for the head), C01 later (the pelvis).
    c01 = SimPod("5350000000000C01", motion=wave_csv(tmp_path / "c01.csv", 8.0))
    c02 = SimPod("5350000000000C02", "pelvis", motion=wave_csv(tmp_path / "c02.csv", 5.0))
    with c01, c02:
        args = ["--assign-only", *url_args([c01, c02]), "--no-usb", "--wave-timeout", "20"]
        result = kit(tmp_path, *args, stdin="n\ny\ns\n")
        assert result.returncode == 1, (result.stdout, result.stderr)
        assert "input ended" in result.stderr and "Traceback" not in result.stderr
        prompts = [line for line in result.stdout.splitlines() if "? [Y/n/s(kip)]" in line]
        assert "pod 5350000000000C02 (LED blinking): PELVIS?" in prompts[0], result.stdout
        assert "pod 5350000000000C01 (LED blinking): PELVIS?" in prompts[1], result.stdout
        assert "pod 5350000000000C02 (LED blinking): HEAD?" in prompts[2], result.stdout
        assert "LEFT FOREARM?" in prompts[3], result.stdout
        assert "pod 5350000000000C02 was pelvis before and is now unassigned" in result.stdout
        assert saved_locations(tmp_path) == {"5350000000000C01": "pelvis"}
        assert info_at(c01.url).body_location is BodyLocation.PELVIS
        assert info_at(c02.url).body_location is BodyLocation.UNASSIGNED
        assert info_at(c01.url).fw_version_str == info_at(c02.url).fw_version_str  # nothing was flashed


def test_a_failing_pod_is_reported_and_the_others_still_flash(tmp_path: Path) -> None:
    image = real_image()
    version = read_uf2(image).firmware_version
    drive = tmp_path / "drive"
    drive.mkdir()
    # D01 (flashed first) has no bootloader drive: it reboots and comes back on its old firmware.
    d01 = SimPod("5350000000000D01", fw_version=OLD_VERSION, motion="still")
    d02 = SimPod("5350000000000D02", bootloader_dir=drive, fw_version=OLD_VERSION, motion="still")
    with d01, d02:
        args = [str(image), *url_args([d01, d02]), "--no-usb", "--mount", str(drive), "--timeout", "2"]
        result = kit(tmp_path, *args)
        assert result.returncode == 1, (result.stdout, result.stderr)
        assert "1 of 2 pod(s) failed to flash" in result.stderr and "Traceback" not in result.stderr
        assert "pod 5350000000000D01: FAILED: no bootloader drive" in result.stdout
        assert f"pod 5350000000000D02: {OLD_VERSION} -> " in result.stdout
        assert "wave it" not in result.stdout  # no assignment after a failed flash
        assert tuple(info_at(d02.url).fw_version) == version
        assert info_at(d01.url).fw_version_str == OLD_VERSION


def test_a_bad_image_fails_before_any_pod_is_touched(tmp_path: Path) -> None:
    broken = tmp_path / "broken.uf2"
    broken.write_bytes(real_image().read_bytes()[:700])
    drive = tmp_path / "drive"
    drive.mkdir()
    with SimPod("5350000000000E01", bootloader_dir=drive, fw_version=OLD_VERSION, motion="still") as sim:
        # Three refusals at once (each is mostly interpreter start-up).
        runs = [
            start_kit(tmp_path, str(broken), "--url", sim.url, "--no-usb", "--mount", str(drive)),
            start_kit(tmp_path, str(tmp_path / "absent.uf2"), "--url", sim.url, "--no-usb"),
            start_kit(tmp_path, "--url", sim.url, "--no-usb"),
        ]
        broken_run, missing, no_file = (finish(run) for run in runs)
        for run, needle in (
            (broken_run, "not a valid pod image"),
            (missing, "no such file"),
            (no_file, "FILE.uf2"),
        ):
            assert run.returncode == 1, (run.stdout, run.stderr)
            assert needle in run.stderr and "Traceback" not in run.stderr
        assert info_at(sim.url).fw_version_str == OLD_VERSION
        assert "bootloader" not in sim.stderr_text()  # it was never rebooted


# --- which_pod_moves -----------------------------------------------------------------------------------


def still(n: int = 200, level_rps: float = 0.01) -> np.ndarray:
    return np.full(n, level_rps)


def waving(n: int = 200, amplitude_rps: float = WAVE_AMPLITUDE_RPS) -> np.ndarray:
    t_s = np.arange(n) / 200.0
    return np.abs(amplitude_rps * np.sin(2 * np.pi * WAVE_FREQUENCY_HZ * t_s))


def test_nobody_moving_is_none() -> None:
    assert which_pod_moves({"A": still(), "B": still(), "C": still()}) is None
    assert which_pod_moves({}) is None
    assert which_pod_moves({"A": np.array([]), "B": still()}) is None


def test_one_pod_waving_is_that_pod() -> None:
    assert which_pod_moves({"A": still(), "B": waving(), "C": still()}) == "B"
    assert which_pod_moves({"B": waving()}) == "B"  # the last unassigned pod
    assert which_pod_moves({"A": [], "B": waving().tolist()}) == "B"  # no samples counts as still


def test_several_moving_is_none() -> None:
    assert which_pod_moves({"A": waving(), "B": waving(), "C": still()}) is None
    # Not above the threshold, yet too close behind the mover for the mover to be clearly the one.
    near_rps = MOVING_MEAN_GYRO_RPS * 0.9
    mover_rps = near_rps * DOMINANCE_RATIO * 0.9
    assert which_pod_moves({"A": still(level_rps=mover_rps), "B": still(level_rps=near_rps)}) is None
    assert which_pod_moves({"A": still(level_rps=mover_rps * 1.2), "B": still(level_rps=near_rps)}) == "A"


def test_below_threshold_is_none() -> None:
    slight = still(level_rps=MOVING_MEAN_GYRO_RPS * 0.8)  # a pod nudged, not waved
    assert which_pod_moves({"A": slight, "B": still()}) is None
    assert which_pod_moves({"A": slight, "B": still()}, moving_mean_gyro_rps=0.5) == "A"
    assert which_pod_moves({"A": still(level_rps=MOVING_MEAN_GYRO_RPS), "B": still()}) == "A"
