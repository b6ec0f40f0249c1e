"""`sipose bench` (edge.bench, edge.cli_bench) on a tiny exported model: every key, sane numbers, no timing
thresholds (the machine is shared)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from edge import cli_bench
from edge.bench import BenchError, BenchSettings, run_bench, synthetic_walk
from edge.cli import CliError

pytest.importorskip("torch")

from fusionkit import export_tiny_model  # noqa: E402

NAME = "sipose_fusion"


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("artifacts")
    export_tiny_model(folder, NAME)
    return folder


def _check_row(row: dict) -> None:
    assert set(row) == {"p50", "p99"}
    assert 0 < row["p50"] <= row["p99"] < 1e6  # microseconds: under a second a step


def test_report_has_every_key_with_sane_numbers(artifacts: Path) -> None:
    settings = BenchSettings(
        model_dir=str(artifacts), n_steps=60, n_warmup=5, pipeline_seconds=0.5, latency_seconds=4.0
    )
    report = run_bench(settings)
    # end to end through the live pipeline (a demo session on pod-sim processes): milliseconds, not seconds
    lat = report["latency_ms"]
    assert 0 < lat["p50"] <= lat["p99"] < 1000.0 and lat["frames"] >= 200
    assert 0 < lat["host"]["step_cpu_ms"]["p50"] <= lat["host"]["step_cpu_ms"]["p99"] < 1000.0
    assert 0.0 <= lat["host"]["steal_pct"] <= 100.0
    assert lat["p50"] - 0.05 <= lat["from_pod_clocks"]["p50"] <= lat["from_pod_clocks"]["p99"] < 1000.0
    # that session's recording replayed: every pose again, faster than it was recorded
    replay = report["replay"]
    assert replay["poses"] == lat["frames"] and replay["speed_x"] > 1.0 and replay["recorded_s"] > 4.0
    assert set(report["step_us"]) == {"int8", "fp32", "torch"}
    for row in report["step_us"].values():
        _check_row(row)  # torch is importable here, so its row is there too
    assert 0 < report["pipeline_fps"] < 1e6
    assert 10 < report["peak_rss_mb"] <= report["peak_rss_mb_with_torch"] < 64_000
    assert report["inputs"]["pipeline_frames"] == 30 and report["inputs"]["threads"] == 1
    json.dumps(report)
    no_torch = run_bench(
        BenchSettings(
            model_dir=str(artifacts),
            n_steps=5,
            n_warmup=0,
            pipeline_seconds=0.2,
            torch=False,
            latency_seconds=0,
        )
    )
    assert no_torch["latency_ms"] is None and no_torch["replay"] is None
    assert no_torch["step_us"]["torch"] is None and no_torch["peak_rss_mb_with_torch"] is None


def test_synthetic_walk_moves_forward() -> None:
    motion = synthetic_walk(2.0)
    assert motion.rot_local.shape == (120, 24, 3, 3)
    speed_mps = np.linalg.norm(np.diff(motion.root_pos_m[:, [0, 2]], axis=0), axis=1) * motion.fps
    np.testing.assert_allclose(speed_mps, 1.2, rtol=0.02)
    assert np.all(np.isfinite(motion.pos_world_m))


def test_cli_writes_the_report_and_refuses_a_missing_model(artifacts: Path, tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="sipose")
    cli_bench.register(parser.add_subparsers(dest="group"))
    out = tmp_path / "bench" / "report.json"
    args = parser.parse_args(
        ["bench", "--report", str(out), "--model-dir", str(artifacts), "--steps", "10", "--warmup", "0",
         "--seconds", "0.2", "--no-torch", "--latency-seconds", "0"]
    )  # fmt: skip
    assert args.func(args) == 0
    report = json.loads(out.read_text())
    _check_row(report["step_us"]["int8"])
    args = parser.parse_args(["bench", "--report", str(out), "--model-dir", str(tmp_path)])
    with pytest.raises(CliError, match="no model to bench"):
        args.func(args)
    with pytest.raises(BenchError, match="n_steps"):
        BenchSettings(n_steps=0)
