"""`sipose pods ...` run as real subprocesses against real pod-sim processes.

Each test gets its own state folder (SIPOSE_STATE_DIR), so pods.json round trips are isolated.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from edge.paths import FIRMWARE_DIR
from edge.pods.client import PodClient
from edge.pods.protocol import BodyLocation, InfoReport
from edge.pods.simulator import SimPod
from edge.pods.transport import open_pod
from edge.uf2 import read_uf2

CLI_TIMEOUT_S = 60


def sipose(state_dir: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SIPOSE_STATE_DIR": str(state_dir)}
    return subprocess.run(
        [sys.executable, "-m", "edge.cli", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=CLI_TIMEOUT_S,
    )


def assert_clean_failure(result: subprocess.CompletedProcess[str], code: int, *needles: str) -> None:
    assert result.returncode == code, (result.returncode, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr, result.stderr
    for needle in needles:
        assert needle in result.stderr, result.stderr


def tiny_rp2350_uf2(version: tuple[int, int, int]) -> bytes:
    """The smallest image the RP2350 ROM (and edge.uf2) accepts: an IMAGE_DEF block, then the version marker.

    IMAGE_DEF (RP2350 datasheet 5.9.3): start marker, IMAGE_TYPE item (exe, ARM, RP2350), LAST item
    covering one word, a zero link, end marker.
    """
    image_def = struct.pack(
        "<I4B4BII", 0xFFFFDED3, 0x42, 0x01, 0x01, 0x10, 0xFF, 0x01, 0x00, 0x00, 0, 0xAB123579
    )
    marker = b"SIPOSE_FW:%d.%d.%d\x00" % version
    payloads = [image_def.ljust(256, b"\x00"), marker.ljust(256, b"\x00")]
    blocks = []
    for index, payload in enumerate(payloads):
        header = struct.pack(
            "<8I",
            0x0A324655,
            0x9E5D5157,
            0x2000,
            0x10000000 + 256 * index,
            256,
            index,
            len(payloads),
            0xE48BFF59,
        )
        blocks.append(header + payload.ljust(476, b"\x00") + struct.pack("<I", 0x0AB16F30))
    return b"".join(blocks)


def pod_info_at(url: str) -> InfoReport:
    with open_pod(url) as transport:
        return PodClient(transport).info()


def test_list_two_simulated_pods(tmp_path: Path) -> None:
    result = sipose(tmp_path, "pods", "list", "--sim", "2", "--no-usb")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert lines[0].split()[:3] == ["url", "serial", "location"]
    rows = [line.split() for line in lines[1:]]
    assert [row[1] for row in rows] == ["5350000000000001", "5350000000000002"]
    assert [row[2] for row in rows] == ["pelvis", "head"]
    for row in rows:
        assert row[0].startswith("sim://127.0.0.1:")
        assert row[3] == "0.1.0" and row[4] == "SIMULATOR"
        assert row[5:7] == ["200", "400"]  # configured report and fusion rates
        assert float(row[7]) == pytest.approx(400.0, rel=0.01)  # IMU rate the pod measured
        assert int(row[9]) > 0  # samples received


def test_no_pods_is_a_clear_error_with_exit_code_2(tmp_path: Path) -> None:
    result = sipose(tmp_path, "pods", "list", "--no-usb")
    assert_clean_failure(result, 2, "no pods found", "udev", "--url")


def test_unreachable_url_is_no_pods(tmp_path: Path) -> None:
    result = sipose(tmp_path, "pods", "monitor", "--url", "sim://127.0.0.1:1", "--no-usb", "--seconds", "1")
    assert_clean_failure(result, 2, "no pods found")


def test_monitor_prints_rates_and_orientation(tmp_path: Path) -> None:
    result = sipose(
        tmp_path, "pods", "monitor", "--sim", "1", "--no-usb", "--seconds", "1.6", "--interval", "0.5"
    )
    assert result.returncode == 0, result.stderr
    blocks = [b for b in result.stdout.split("\n\n") if b.strip()]
    assert len(blocks) >= 2
    header, row = blocks[-1].splitlines()[:2]
    assert "yaw" in header and "temp C" in header
    fields = row.split()
    assert fields[0] == "5350000000000001" and fields[1] == "pelvis"
    assert float(fields[2]) == pytest.approx(200.0, rel=0.1)
    assert fields[-1] == "up"


def test_set_location_round_trip(tmp_path: Path) -> None:
    # No --location: the pod boots with what its flash holds (nothing yet: unassigned).
    with SimPod("5350000000000C01", flash=tmp_path / "flash.bin") as sim:
        assert pod_info_at(sim.url).body_location is BodyLocation.UNASSIGNED
        result = sipose(
            tmp_path, "pods", "set-location", "5350000000000c01", "left-forearm", "--url", sim.url, "--no-usb"
        )
        assert result.returncode == 0, result.stderr
        assert json.loads((tmp_path / "pods.json").read_text()) == {
            "version": 1,
            "pods": {"5350000000000C01": "left_forearm"},
        }
        assert pod_info_at(sim.url).body_location is BodyLocation.LEFT_FOREARM
        listed = sipose(tmp_path, "pods", "list", "--url", sim.url, "--no-usb")
        assert listed.returncode == 0, listed.stderr
        assert listed.stdout.splitlines()[1].split()[2] == "left_forearm"
        # The pod saved it in its flash: a fresh boot of the same pod comes up at the new location.
        sim.restart()
        assert pod_info_at(sim.url).body_location is BodyLocation.LEFT_FOREARM

        bad = sipose(
            tmp_path, "pods", "set-location", "5350000000000C01", "elbow", "--url", sim.url, "--no-usb"
        )
        assert_clean_failure(bad, 1, "'elbow'")
        absent = sipose(
            tmp_path, "pods", "set-location", "5350000000000C99", "head", "--url", sim.url, "--no-usb"
        )
        assert_clean_failure(absent, 2, "5350000000000C99 is not connected")


def test_calibrate_still_pods_and_refuse_moving_ones(tmp_path: Path) -> None:
    with (
        SimPod("5350000000000C11", "pelvis", motion="still") as a,
        SimPod("5350000000000C12", "head", motion="still") as b,
    ):
        result = sipose(
            tmp_path, "pods", "calibrate", "--seconds", "1", "--url", a.url, "--url", b.url, "--no-usb"
        )
        assert result.returncode == 0, result.stderr
        lines = [line for line in result.stdout.splitlines() if "gyro bias" in line]
        assert len(lines) == 2 and all(line.endswith("saved") for line in lines)
        info = pod_info_at(a.url)
        assert info.calib_flags & 1  # gyro bias stored
        printed_rad_s = lines[0].split("= [")[1].split("]")[0].split(", ")
        # The pod keeps refining the bias on-line after the calibration, so INFO is near, not equal.
        assert [float(v) for v in printed_rad_s] == pytest.approx(list(info.gyro_bias_rps), abs=0.01)
        assert any(abs(float(v)) > 1e-4 for v in printed_rad_s)  # the simulated gyro has a real bias
    with SimPod("5350000000000C13", "pelvis", motion="walk") as walking:
        moved = sipose(tmp_path, "pods", "calibrate", "--seconds", "1", "--url", walking.url, "--no-usb")
        assert moved.returncode == 1
        assert "moved during calibration" in moved.stdout and "Traceback" not in moved.stderr
    bad = sipose(tmp_path, "pods", "calibrate", "--seconds", "20", "--no-usb")
    assert_clean_failure(bad, 1, "--seconds 20")


def built_images() -> list[Path]:
    return sorted((FIRMWARE_DIR / "target" / "uf2").glob("*rp2350*.uf2"))


@pytest.mark.parametrize("image", ["tiny", *[p.name for p in built_images()]])
def test_flash_through_the_simulated_bootloader(tmp_path: Path, image: str) -> None:
    if image == "tiny":
        uf2 = tmp_path / "sipose-pod-0.2.0.uf2"
        uf2.write_bytes(tiny_rp2350_uf2((0, 2, 0)))
    else:
        uf2 = FIRMWARE_DIR / "target" / "uf2" / image
    version = read_uf2(uf2).firmware_version
    assert version is not None
    drive = tmp_path / "drive"
    drive.mkdir()
    with SimPod("5350000000000F01", "head", bootloader_dir=drive, fw_version="0.0.9") as sim:
        args = [
            "pods",
            "flash",
            str(uf2),
            "--url",
            sim.url,
            "--no-usb",
            "--mount",
            str(drive),
            "--timeout",
            "15",
        ]
        result = sipose(tmp_path, *args)
        assert result.returncode == 0, (result.stdout, result.stderr)
        dotted = ".".join(map(str, version))
        assert f"flashed pod 5350000000000F01: 0.0.9 -> {dotted}" in result.stdout
        assert tuple(pod_info_at(sim.url).fw_version) == version


def test_flash_rejects_a_bad_image_before_touching_the_pod(tmp_path: Path) -> None:
    broken = tmp_path / "broken.uf2"
    broken.write_bytes(tiny_rp2350_uf2((0, 2, 0))[:700])
    result = sipose(tmp_path, "pods", "flash", str(broken), "--no-usb")
    assert_clean_failure(result, 1, "not a valid pod image")
    missing = sipose(tmp_path, "pods", "flash", str(tmp_path / "absent.uf2"), "--no-usb")
    assert_clean_failure(missing, 1, "no such file")
