"""`sipose demo` end to end: the real console script, six real pod-sim processes, the real manager."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path


def test_demo_runs_and_reports_honest_figures(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "edge.cli", "demo", "--seconds", "6", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert "sipose demo" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    pods = summary["pods"]
    assert len(pods) == 6
    unplugged = summary["unplugged"]["serial"]
    for pod in pods:
        if pod["serial"] == unplugged:
            # Unplugged for 1 s at 200 Hz: at least 200 samples missing, and it came back.
            assert pod["missing_samples"] >= 200
            assert pod["reconnects"] >= 1
            continue
        assert pod["missing_samples"] == 0
        assert pod["samples"] >= 0.95 * 200 * 6
        assert pod["clock_error_max_ms"] < 1.0
        # The fit finds each pod's own clock error; over 6 s, 0.1 ms of delay noise alone is ~17 ppm.
        assert abs(pod["clock_ppm_fit"] - pod["clock_ppm_true"]) < 40.0
    # Every tick has all pods except around the unplug (1 s = 60 ticks, plus re-attach time).
    assert summary["ticks"] >= 0.95 * 6 * 60
    assert 50 <= summary["ticks_missing_pod"] <= 120
    with open(out / "imu_60hz.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == summary["ticks"]
    assert all(row["pelvis_valid"] == "1" for row in rows)
