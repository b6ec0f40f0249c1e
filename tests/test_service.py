"""`sipose service` as systemd runs it: a real process with a real NOTIFY_SOCKET and WATCHDOG_USEC, six real
pod-sim processes (one unplugged mid-run), recorded keypoints through the camera thread (with the clip's
2 s camera dropout), the status page, the recording, SIGTERM; then a restart that reuses the calibration."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from simkit import sim_kit  # the tests folder is on sys.path
from test_status_page import chromium  # noqa: E402 - the tests folder is on sys.path

from edge.service.app import ServiceConfig, Watchdog, pods_booted_before
from edge.service.notify import SystemdNotifier

REPO = Path(__file__).resolve().parent.parent
WRITE_SCREENSHOT = os.environ.get("SIPOSE_WRITE_SCREENSHOT") == "1"


class NotifySocket:
    """A real AF_UNIX datagram socket standing in for systemd's; every datagram with its arrival time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def times(self, line: str) -> list[float]:
        return [t for t, text in self.messages if line in text.splitlines()]

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get_json(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=2) as reply:
        return json.loads(reply.read())


def test_deploy_config_is_the_service_default() -> None:
    assert ServiceConfig.load(REPO / "deploy" / "config.json") == ServiceConfig()


def test_watchdog_is_fed_only_while_the_loop_beats(tmp_path: Path) -> None:
    sock = NotifySocket(tmp_path / "notify")
    try:
        notifier = SystemdNotifier({"NOTIFY_SOCKET": str(sock.path), "WATCHDOG_USEC": "200000"})
        dog = Watchdog(notifier, stale_after_s=0.3).start()
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:  # a healthy loop
            dog.beat()
            time.sleep(0.02)
        fed_healthy = len(sock.times("WATCHDOG=1"))
        time.sleep(1.0)  # the loop is stuck: no beats
        dog.stop()
        fed_after = len(sock.times("WATCHDOG=1"))
    finally:
        sock.close()
    assert fed_healthy >= 7  # every 0.1 s (half of WATCHDOG_USEC)
    assert fed_after - fed_healthy <= 3  # within stale_after_s it stops
    assert dog.withheld >= 5


def test_pods_booted_before() -> None:
    class Sample:
        def __init__(self, t_pod_us: int) -> None:
            self.sample = type("S", (), {"t_pod_us": t_pod_us})()

    now = 1_000_000.0
    up_100s = {"a": Sample(100_000_000), "b": Sample(150_000_000)}
    assert pods_booted_before(up_100s, now - 50.0, now)  # calibrated 50 s ago: the pods ran since
    assert not pods_booted_before(up_100s, now - 120.0, now)  # pod a rebooted since
    assert not pods_booted_before({}, now - 1.0, now)


@pytest.fixture()
def kit(tmp_path: Path):
    """Six pod-sims on the demo clip (pod 3's link drops once, mid-clip) and its recorded 2D keypoints; the
    service process starts in the 4 s before the pods boot."""
    with sim_kit(tmp_path, seconds=5.0, boot_delay_s=4.0, drop_link_mid_clip=3) as kit:
        yield kit


def stop_service(proc: subprocess.Popen[str]) -> str:
    """systemctl stop: SIGTERM, then the process's output once it exited."""
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    return out


def reattached(snapshot: dict) -> bool:
    pods = snapshot.get("pods", [])
    return len(pods) == 6 and all(p["connected"] for p in pods) and sum(p["reconnects"] for p in pods) >= 1


def start_service(tmp_path: Path, config: dict, sock: NotifySocket) -> subprocess.Popen[str]:
    path = tmp_path / f"service-{time.monotonic_ns()}.json"
    path.write_text(json.dumps(config))
    env = dict(os.environ, NOTIFY_SOCKET=str(sock.path), WATCHDOG_USEC="2000000",
               SIPOSE_STATE_DIR=str(tmp_path / "state"))  # fmt: skip
    return subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "service", "--config", str(path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=REPO,
    )  # fmt: skip


def test_service_boots_calibrates_records_and_survives(kit, tmp_path: Path) -> None:
    scene, boot_s, kp = kit.scene, kit.boot_s, kit.keypoints_path
    sock = NotifySocket(tmp_path / "notify.sock")
    port = free_port()
    _, ref1 = scene.window("reference")
    config = {
        "subject": "field", "pods": {"urls": kit.pod_urls, "scan_usb": False},
        "camera": f"keypoints://{kp}?clock=recorded", "reference_s": ref1 - 0.5, "udp": None,
        "recordings": str(tmp_path / "card"), "status_address": f"127.0.0.1:{port}",
    }  # fmt: skip
    proc = start_service(tmp_path, config, sock)
    snapshots: list[dict] = []
    shot = False
    t_started = time.monotonic()
    try:
        # to the clip's end, and on (the pods loop their motion) until the unplugged pod is seen back
        clip_end_s = boot_s + float(scene.t_s[-1]) + 1.0
        while time.monotonic() < clip_end_s + 20.0:
            if time.monotonic() > clip_end_s and snapshots and reattached(snapshots[-1]):
                break
            time.sleep(0.5)
            assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
            try:
                snapshots.append(get_json(f"http://127.0.0.1:{port}/status.json"))
            except OSError:
                pass  # the page comes up a moment after the process
            if WRITE_SCREENSHOT and not shot and snapshots and snapshots[-1].get("pose"):
                shot = True  # the README's picture: this service, mid-capture
                chromium(tmp_path / "profile", f"--screenshot={REPO / 'docs' / 'status-page.png'}",
                         "--window-size=1280,900", f"http://127.0.0.1:{port}/")  # fmt: skip
        out = stop_service(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert proc.returncode == 0, out
    result = json.loads(out[out.index("{") :])

    # the notify protocol: READY first, the watchdog fed all along (also through the pod's unplug), STOPPING
    ready = sock.times("READY=1")
    feeds = sock.times("WATCHDOG=1")
    assert ready and ready[0] - t_started < 30 and sock.times("STOPPING=1")
    assert len(feeds) >= (feeds[-1] - ready[0]) / 1.0 - 3  # every 1 s (half of WATCHDOG_USEC)
    assert max(np.diff(feeds)) < 2.0, np.diff(feeds)  # never stale long enough for systemd to act
    assert any(text.startswith("STATUS=") and "recording recording" in text for _, text in sock.messages)

    # it calibrated itself, carried the camera dropout, re-attached the unplugged pod
    assert result["calibrated"] and result["calibration"] == "calibrated", result
    assert result["pipeline"]["poses"] > 100 and result["pipeline"]["camera_missing_ticks"] > 30
    final = snapshots[-1]
    assert {p["location"] for p in final["pods"]} == set(final["expected_locations"])
    assert reattached(final)
    assert final["calibration"]["state"] == "calibrated" and final["recording"]["state"] == "recording"
    assert final["recording"]["bytes"] > 100_000 and final["recording"]["free_bytes"] > 0
    assert final["pose"] is not None and len(final["pose"]["joints_m"]) == 24
    assert any(s.get("calibration", {}).get("state") == "collecting" for s in snapshots)

    # the recording: finished cleanly, every raw input, the calibration, the model, the poses
    files = result["recording"]["files"]
    assert result["recording"]["state"] == "closed" and result["recording"]["dropped"] == 0
    with open(files[0], "rb") as f:
        topics = [ch.topic for _, ch, _ in make_reader(f).iter_messages()]
    for topic in ("/pods/samples", "/camera/keypoints2d", "/camera/keypoints3d", "/camera/calibration",
                  "/calibration", "/model", "/pose"):  # fmt: skip
        assert topic in topics, topic
    assert topics.count("/pose") == result["pipeline"]["poses"]

    # a restart (Restart=on-failure) while the pods kept running: the stored calibration is reused
    sock2 = NotifySocket(tmp_path / "notify2.sock")
    proc2 = start_service(tmp_path, dict(config, seconds=2.0, status_address=None), sock2)
    try:
        out2, _ = proc2.communicate(timeout=60)
    finally:
        sock2.close()
    assert proc2.returncode == 0, out2
    result2 = json.loads(out2[out2.index("{") :])
    assert result2["calibration"] == "reused" and result2["pipeline"]["poses"] > 60, result2


def test_service_waits_for_a_camera_not_plugged_in(kit, tmp_path: Path) -> None:
    """No OAK-D on this machine: the service says it is waiting for it (STATUS=, the status page), keeps
    the watchdog fed, and stops cleanly on SIGTERM."""
    sock = NotifySocket(tmp_path / "notify.sock")
    port = free_port()
    config = {
        "subject": "field", "pods": {"urls": kit.pod_urls, "scan_usb": False}, "camera": "oakd://",
        "udp": None, "recordings": str(tmp_path / "card"), "status_address": f"127.0.0.1:{port}",
    }  # fmt: skip
    proc = start_service(tmp_path, config, sock)
    try:
        deadline = time.monotonic() + 40
        waiting = False
        while time.monotonic() < deadline and not waiting:
            time.sleep(0.5)
            waiting = any("waiting for the camera" in text for _, text in sock.messages)
        time.sleep(2.5)  # a few more watchdog periods while waiting
        page = get_json(f"http://127.0.0.1:{port}/status.json")
        out = stop_service(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        sock.close()
    assert waiting, sock.messages
    assert page["camera"]["state"].startswith("waiting") and "OAK" in page["camera"]["state"]
    feeds = sock.times("WATCHDOG=1")
    assert len(feeds) >= 2 and feeds[-1] > sock.times("READY=1")[0]
    assert proc.returncode == 0, out
    assert json.loads(out[out.index("{") :])["camera"] == "never found"
