"""The status page on a real loopback socket: its routes over urllib, and the page itself run in headless
Chromium (the DOM after its JS polled the server, and a screenshot).

(The README's picture is of the real service: tests/test_service.py with SIPOSE_WRITE_SCREENSHOT=1.)
"""

from __future__ import annotations

import json
import logging
import math
import os
import signal
import socket
import subprocess
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from edge import __version__
from edge.body.fk import forward_kinematics
from edge.body.shape import MEAN_BODY
from edge.body.skeleton import IMU_SITE_ORDER, N_JOINTS, PARENTS
from edge.errors import SiposeError
from edge.service.status_page import StatusPageError, StatusServer, parse_address

REPO = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
SCREEN_W_PX, SCREEN_H_PX = 1280, 900
MISSING_LOCATION = "right_lower_leg"
RECORDING_FILE = "/var/lib/sipose/recordings/sipose-20250301-120304-000.mcap"
SERIALS = {
    "pelvis": "5A1B2C3D4E5F6071",
    "head": "5A1B2C3D4E5F6072",
    "left_forearm": "5A1B2C3D4E5F6073",
    "right_forearm": "5A1B2C3D4E5F6074",
    "left_lower_leg": "5A1B2C3D4E5F6075",
}


def rest_pose() -> dict:
    """The mean body in its rest pose, feet on the floor (y = 0), as the service sends a pose."""
    rot_local = np.tile(np.eye(3), (1, N_JOINTS, 1, 1))  # (1, 24, 3, 3)
    pelvis_height_m = -float(MEAN_BODY.rest_positions_m()[:, 1].min())
    root_pos_m = np.array([[0.2, pelvis_height_m, 1.5]])  # (1, 3)
    joints_m, _ = forward_kinematics(rot_local, MEAN_BODY, root_pos_m)  # (1, 24, 3)
    return {
        "t_s": 123.4,
        "joints_m": joints_m[0].tolist(),
        "parents": list(PARENTS),
        "root_pos_m": root_pos_m[0].tolist(),
        "flags": 0,
    }


def full_snapshot() -> dict:
    """Five of the six pods (one of them unplugged), a camera, a calibration, a recording and a pose."""
    pods = [
        {
            "serial": serial,
            "location": location,
            "connected": location != "left_forearm",
            "rate_hz": 200.1 if location != "left_forearm" else 0.0,
            "missing_samples": 3 if location == "head" else 0,
            "bad_reports": 0,
            "reconnects": 2 if location == "left_forearm" else 0,
            "temperature_c": 31.5,
            "last_seen_s": 0.01 if location != "left_forearm" else 4.2,
        }
        for location, serial in SERIALS.items()
    ]
    return {
        "service": {"state": "capturing", "uptime_s": 3723.4, "version": __version__, "error": ""},
        "pods": pods,
        "expected_locations": list(IMU_SITE_ORDER),
        "camera": {
            "url": "oakd://",
            "state": "streaming",
            "frames": 700,
            "fps": 59.8,
            "errors": 0,
            "seen": True,
        },
        "calibration": {"state": "calibrated", "subject": "alice", "detail": "T-pose at 12:03:04"},
        "recording": {
            "state": "recording",
            "file": RECORDING_FILE,
            "bytes": 1234567,
            "free_bytes": 12345678901,
            "messages": 3400,
            "dropped": 0,
            "error": "",
        },
        "pose": rest_pose(),
    }


@contextmanager
def serving(snapshot: Callable[[], dict], address: str = "127.0.0.1:0") -> Iterator[StatusServer]:
    server = StatusServer(address, snapshot).start()
    try:
        yield server
    finally:
        server.stop()


def get(url: str) -> tuple[int, dict[str, str], bytes]:
    """(status, headers, body) of a GET, error statuses included."""
    try:
        with urllib.request.urlopen(url, timeout=5) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as err:
        return err.code, dict(err.headers), err.read()


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("127.0.0.1:8080", ("127.0.0.1", 8080)),
        ("[::1]:8080", ("::1", 8080)),
        (":8080", ("127.0.0.1", 8080)),
        ("0.0.0.0:0", ("0.0.0.0", 0)),
        (" localhost:9000 ", ("localhost", 9000)),
    ],
)
def test_parse_address(text: str, expected: tuple[str, int]) -> None:
    assert parse_address(text) == expected


@pytest.mark.parametrize(
    "text", ["8080", "127.0.0.1", "127.0.0.1:http", ":65536", "::1:8080", "[::1:8080", "[nope]:80"]
)
def test_parse_address_rejects(text: str) -> None:
    with pytest.raises(StatusPageError, match="status address") as err:
        parse_address(text)
    assert isinstance(err.value, SiposeError)


def test_routes(capfd: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture) -> None:
    snapshot = full_snapshot()
    caplog.set_level(logging.DEBUG, logger="edge.service.status_page")
    with serving(lambda: snapshot) as server:
        host, port = parse_address(server.url.removeprefix("http://").rstrip("/"))
        assert host == "127.0.0.1" and port > 0  # port 0 became the bound port

        status, headers, body = get(server.url)
        assert status == 200 and headers["Content-Type"].startswith("text/html")
        page = body.decode()
        assert "<canvas" in page and "status.json" in page
        # works offline: nothing is loaded from anywhere else
        for external in ("<link", " src=", "url(", "http://", "https://", "@import"):
            assert external not in page, external

        status, headers, body = get(server.url + "status.json")
        assert status == 200 and headers["Content-Type"] == "application/json"
        assert headers["Cache-Control"] == "no-store"
        assert json.loads(body) == snapshot

        status, _, body = get(server.url + "status.json?t=17")  # a cache-buster query is fine
        assert status == 200 and json.loads(body) == snapshot

        assert get(server.url + "healthz")[:1] == (200,) and get(server.url + "healthz")[2] == b"ok\n"
        for path in ("nope", "status.json/x", "static/app.js"):
            status, _, body = get(server.url + path)
            assert status == 404, path
    # requests go to logging, never to the service's stderr
    assert capfd.readouterr().err == ""
    assert any("GET /healthz" in r.getMessage() and r.levelno == logging.DEBUG for r in caplog.records)


def test_raising_snapshot_gives_500_and_the_server_lives_on() -> None:
    state = {"fail": True}

    def snapshot() -> dict:
        if state["fail"]:
            raise RuntimeError("pod manager not started")
        return {"service": {"state": "capturing"}}

    with serving(snapshot) as server:
        status, _, body = get(server.url + "status.json")
        assert status == 500 and b"RuntimeError: pod manager not started" in body
        assert get(server.url + "healthz")[0] == 200
        state["fail"] = False
        status, _, body = get(server.url + "status.json")
        assert status == 200 and json.loads(body) == {"service": {"state": "capturing"}}


def test_unserialisable_snapshot_gives_500_and_nan_becomes_null() -> None:
    snapshots = iter(
        [{"camera": {"fps": math.nan, "frames": np.int64(3)}, "joints": np.zeros((2, 3))}, {"x": object()}]
    )
    with serving(lambda: next(snapshots)) as server:
        status, _, body = get(server.url + "status.json")
        assert status == 200
        # the browser's JSON.parse rejects NaN, so none may be sent
        decoded = json.loads(body, parse_constant=lambda name: pytest.fail(f"{name} in status.json"))
        assert decoded == {"camera": {"fps": None, "frames": 3}, "joints": [[0.0, 0.0, 0.0]] * 2}
        status, _, body = get(server.url + "status.json")
        assert status == 500 and b"TypeError" in body


def test_port_in_use_is_a_clear_error() -> None:
    with serving(dict) as server:
        port = parse_address(server.url.removeprefix("http://").rstrip("/"))[1]
        with pytest.raises(StatusPageError, match=f"cannot serve the status page on 127.0.0.1:{port}"):
            StatusServer(f"127.0.0.1:{port}", dict).start()
    server.stop()  # a second stop is harmless


def test_ipv6_loopback() -> None:
    try:
        with socket.socket(socket.AF_INET6) as probe:
            probe.bind(("::1", 0))
    except OSError as err:
        pytest.skip(f"no IPv6 loopback on this machine: {err}")
    with serving(lambda: {"service": {"state": "idle"}}, "[::1]:0") as server:
        assert server.url.startswith("http://[::1]:")
        status, _, body = get(server.url + "status.json")
        assert status == 200 and json.loads(body)["service"]["state"] == "idle"


# --- the page in a real browser -------------------------------------------------------------------------

needs_chromium = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="headless Chromium not installed (apt-get install chromium)"
)


def chromium(profile_dir: Path, *args: str) -> str:
    """Headless Chromium with a private profile and 3 s of virtual time for the page's JS; its stdout."""
    command = [
        str(CHROMIUM),
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--no-first-run",
        "--hide-scrollbars",
        f"--user-data-dir={profile_dir}",
        "--virtual-time-budget=3000",
        *args,
    ]
    # its own session, so a hung browser and all its helper processes can be killed together
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise
    assert proc.returncode == 0, err[-2000:]
    return out


class Dom(HTMLParser):
    """The text of every element with an id, and every table row with data-location (class, text)."""

    def __init__(self, html: str) -> None:
        super().__init__()
        self.by_id: dict[str, str] = {}
        self.rows: dict[str, list[tuple[str, str]]] = {}
        self.body_attrs: dict[str, str] = {}
        self._open: list[tuple[str, dict[str, str], list[str]]] = []
        self.feed(html)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        attributes = {k: v or "" for k, v in attrs}
        if tag == "body":
            self.body_attrs = attributes
        if tag in ("br", "meta", "input", "img"):
            return
        self._open.append((tag, attributes, []))

    def handle_endtag(self, tag: str) -> None:
        while self._open:
            open_tag, attributes, parts = self._open.pop()
            text = " ".join(" ".join(parts).split())
            if self._open:
                self._open[-1][2].append(text)
            if "id" in attributes:
                self.by_id[attributes["id"]] = text
            if open_tag == "tr" and "data-location" in attributes:
                row = (attributes.get("class", ""), text)
                self.rows.setdefault(attributes["data-location"], []).append(row)
            if open_tag == tag:
                return

    def handle_data(self, data: str) -> None:
        if self._open:
            self._open[-1][2].append(data)


@needs_chromium
def test_page_renders_the_snapshot(tmp_path: Path) -> None:
    snapshot = full_snapshot()
    with serving(lambda: snapshot) as server:
        dom = Dom(chromium(tmp_path / "profile", "--dump-dom", server.url))
    assert int(dom.body_attrs["data-updates"]) >= 2  # the JS ran and kept polling
    assert dom.by_id["conn"] == "live"
    assert list(dom.rows) == list(IMU_SITE_ORDER)  # the six expected sites, in order
    for location, serial in SERIALS.items():
        ((row_class, text),) = dom.rows[location]
        assert serial in text and location in text
        assert row_class == ("disconnected" if location == "left_forearm" else "pod")
    assert "200.1" in dom.rows["pelvis"][0][1] and "31.5" in dom.rows["pelvis"][0][1]
    ((row_class, text),) = dom.rows[MISSING_LOCATION]
    assert row_class == "missing" and "missing" in text
    assert dom.by_id["pods-summary"] == "4 connected, 1 missing"
    assert dom.by_id["rec-file"] == RECORDING_FILE
    assert dom.by_id["rec-size"] == "1.2 MB" and dom.by_id["rec-free-on-card"] == "12.3 GB"
    assert dom.by_id["cal-state"] == "calibrated" and dom.by_id["cal-subject"] == "alice"
    assert dom.by_id["cam-subject-seen"] == "yes" and dom.by_id["cam-fps"] == "59.8"
    assert dom.by_id["svc-uptime"] == "1 h 02 min 03 s" and dom.by_id["svc-version"] == __version__
    root = snapshot["pose"]["root_pos_m"]
    assert dom.by_id["pose-text"].startswith("root " + ", ".join(f"{v:.3f}" for v in root) + " m")


@needs_chromium
def test_page_survives_a_sparse_snapshot(tmp_path: Path) -> None:
    """An older service's snapshot: no pods, no pose, most panels absent."""
    snapshot = {"service": {"state": "starting", "uptime_s": 1.0}, "pods": [], "pose": None}
    with serving(lambda: snapshot) as server:
        dom = Dom(chromium(tmp_path / "profile", "--dump-dom", server.url))
    assert int(dom.body_attrs["data-updates"]) >= 2
    assert dom.by_id["svc-state"] == "starting"
    assert dom.by_id["pose-text"] == "no pose yet"
    assert "no pods reported" in dom.by_id["pods-body"]
    for panel in ("cam-kv", "cal-kv", "rec-kv"):
        assert dom.by_id[panel] == "not reported", panel


@needs_chromium
def test_page_survives_malformed_panels(tmp_path: Path) -> None:
    """Wrong types everywhere: each panel copes or blanks itself, and polling goes on."""
    snapshot = {
        "service": {"state": "capturing", "uptime_s": "long"},
        "pods": "none",
        "expected_locations": None,
        "camera": [1, 2],
        "calibration": {"state": "reused", "subject": None},
        "recording": {"state": "off", "bytes": "big", "free_bytes": None},
        "pose": {"joints_m": [[0.0, 1.0]], "parents": [-1]},
    }
    with serving(lambda: snapshot) as server:
        dom = Dom(chromium(tmp_path / "profile", "--dump-dom", server.url))
    assert int(dom.body_attrs["data-updates"]) >= 2 and dom.by_id["conn"] == "live"
    assert dom.by_id["svc-uptime"] == "–" and dom.by_id["cam-kv"] == "not reported"
    assert dom.by_id["cal-state"] == "reused" and dom.by_id["cal-subject"] == "–"
    assert dom.by_id["rec-size"] == "–" and dom.by_id["rec-state"] == "off"
    assert dom.by_id["pose-text"] == "pose malformed"


@needs_chromium
def test_page_shows_connection_lost(tmp_path: Path) -> None:
    def snapshot() -> dict:
        raise RuntimeError("capture loop stalled")

    with serving(snapshot) as server:
        dom = Dom(chromium(tmp_path / "profile", "--dump-dom", server.url))
    assert dom.body_attrs["data-updates"] == "0"
    assert "stale" in dom.body_attrs["class"]
    assert dom.by_id["conn"].startswith("connection lost: status 500")
    assert "capture loop stalled" in dom.by_id["conn"]


@needs_chromium
def test_screenshot(tmp_path: Path) -> None:
    png_path = tmp_path / "status-page.png"
    snapshot = full_snapshot()
    with serving(lambda: snapshot) as server:
        chromium(
            tmp_path / "profile",
            f"--screenshot={png_path}",
            f"--window-size={SCREEN_W_PX},{SCREEN_H_PX}",
            server.url,
        )
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png_path.stat().st_size < 300_000
    with Image.open(png_path) as image:
        assert image.format == "PNG" and image.size == (SCREEN_W_PX, SCREEN_H_PX)
        rgb = np.asarray(image.convert("RGB")).astype(np.int16)  # (H, W, 3)
    assert rgb.std() > 10 and len(np.unique(rgb.reshape(-1, 3), axis=0)) > 50  # not blank

    def pixels_near(color_hex: str, region: np.ndarray) -> int:
        color = np.array([int(color_hex[i : i + 2], 16) for i in (1, 3, 5)])
        return int((np.abs(region - color).max(axis=-1) <= 6).sum())

    assert pixels_near("#fee2e2", rgb) > 2000  # the missing pod's red row
    skeleton_region = rgb[:, 2 * SCREEN_W_PX // 3 :]  # the right-hand column holds the two views
    assert pixels_near("#334155", skeleton_region) > 300  # bones drawn on the canvases
