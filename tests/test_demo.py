"""`sipose demo` end to end: the real console script, six pod-sim processes, the simulated camera, the
calibration session, the shipped int8 model, the UDP stream, and the files it writes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from edge.demo_clip import load_demo_clip
from edge.mocap.retarget import load_motion

SECONDS = 5.0


def test_demo_runs_and_reports_honest_figures(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "edge.cli", "demo", "--seconds", str(SECONDS), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "sipose demo" in proc.stdout and "latency" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())

    # The session calibrated itself on the T-pose and tracked the clip. A live loop that falls behind skips
    # ticks (counted) rather than lag: on a busy 2-core machine it keeps most of them.
    assert summary["clip"]["frames"] >= 0.6 * SECONDS * 60
    assert summary["frames"] + summary["ticks_skipped"] >= 0.95 * (SECONDS * 60)
    assert summary["calibration"]["bone_length_error_mm_mean"] < 30.0
    # The 2 s camera dropout mid-clip was carried (frames flagged, the pipeline kept producing poses).
    assert summary["camera_dropout_frames_carried"] >= 0.6 * 120
    # (less a tick or two at the dropout's start: a tick that runs before its own camera frame is in uses
    # the one before, still fresh)
    assert summary["pipeline"]["camera_missing_ticks"] >= summary["camera_dropout_frames_carried"] - 2
    acc = summary["accuracy"]
    assert acc["jpe_mm"] < 150.0 and acc["sip_deg"] < 40.0
    assert acc["te_cm_camera"] < 40.0 and acc["te_cm_dropout"] < 80.0
    lat = summary["latency_ms"]
    assert 0.0 < lat["p50"] <= lat["p99"] < 1000.0
    # measured from the samples' times on the pods' fitted clocks (the quickest transport seen) it can only
    # be longer: it adds the link's jitter and any wait before a sample was stamped
    clocks = lat["from_pod_clocks"]
    assert lat["p50"] < clocks["p50"] <= clocks["p99"] < 1000.0 and clocks["p99"] >= lat["p99"] - 0.05
    assert "latency from the samples' times on the pods' clocks" in proc.stdout
    # The tick loop ran on a CPU of its own where there are two (edge.runner.TickCpu).
    allowed = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
    assert summary["tick_cpu"] == (max(allowed) if len(allowed) >= 2 else None)
    # The host's share (edge.host): the CPU a step took, under the wall-clock step; the steal time of the
    # whole machine and of the tick's CPU, percentages (Linux has /proc/stat).
    host = summary["host"]
    assert 0.0 < host["step_cpu_ms"]["p50"] <= host["step_cpu_ms"]["p99"] < 1000.0
    assert 0.0 <= host["steal_pct"] <= 100.0
    assert (host["steal_pct_tick_cpu"] is None) == (summary["tick_cpu"] is None)
    assert "host: a step took" in proc.stdout

    # Six pods; the one whose link dropped came back.
    pods = summary["pods"]
    assert len(pods) == 6 and sum(p["reconnects"] for p in pods) >= 1
    assert all(p["bad_reports"] == 0 for p in pods)

    # The BVH reloads with our own loader, one frame per pose, the subject's calibrated skeleton.
    motion = load_motion(out / "poses.bvh")
    assert motion.source == "sipose" and motion.n_frames == summary["pipeline"]["poses"]
    clip = load_demo_clip()
    assert np.mean(np.abs(motion.shape.bone_lengths_m - clip.shape.bone_lengths_m)) < 0.03
    preview = cv2.imread(str(out / "preview.png"))
    assert preview is not None and preview.shape[0] > 100 and preview.std() > 5.0
