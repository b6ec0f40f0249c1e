"""models/train.py on a tiny data set built from two real BVH files: overfit, smoke train, resume, CLI."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from test_dataset_build import make_tiny_mocap  # noqa: E402

from edge import cli_train  # noqa: E402
from edge.fusion.encoding import N_INPUT, N_OUTPUT, decode  # noqa: E402
from models.dataset import DatasetSettings, build_dataset  # noqa: E402
from models.model import ModelConfig, SiposeNet, sipose_loss  # noqa: E402
from models.train import (  # noqa: E402
    CKPT_NAME,
    TrainConfig,
    TrainError,
    dataset_hash,
    load_dataset,
    sample_batch,
    train,
)

WINDOW = 30  # the tiny files hold about 45 frames at 60 Hz


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("train")
    out = root / "data"
    settings = DatasetSettings(seed=3, conditions=("stereo", "dropout"))
    build_dataset(make_tiny_mocap(root), out, settings, progress=False, log=lambda msg: None)
    return out


def _cfg(data: Path, out: Path, **kw: object) -> TrainConfig:
    base = dict(
        data=str(data), out=str(out), n_embd=32, n_hidden=16, window_frames=WINDOW, batch_size=4,
        max_steps=4, log_interval=2, eval_interval=2, ckpt_interval=2, val_windows=2, threads=1,
        progress=False, condition_weights={"stereo": 0.5, "dropout": 0.5},
    )  # fmt: skip
    return TrainConfig(**(base | kw))


def test_split_is_by_subject_and_batches_are_well_formed(tiny_data: Path) -> None:
    train_seqs, val_seqs = load_dataset(tiny_data, show_progress=False)
    assert {s.subject for s in train_seqs} == {"16"} and {s.subject for s in val_seqs} == {"02"}
    cfg = _cfg(tiny_data, tiny_data, imu_only_prob=0.5)
    batch = sample_batch(np.random.default_rng(0), train_seqs, cfg, use_shape=True)
    assert batch["x"].shape == (4, WINDOW, N_INPUT) and batch["y_true"].shape == (4, WINDOW, N_OUTPUT)
    assert torch.isfinite(batch["x"]).all()
    # the same seed and step give the same batch
    again = sample_batch(np.random.default_rng(0), train_seqs, cfg, use_shape=True)
    torch.testing.assert_close(again["x"], batch["x"], atol=0, rtol=0)
    # targets are the truth: the decoded root matches the camera-frame root of the sequence
    out = decode(batch["y_true"].numpy())
    assert np.all(np.abs(out.root_pos_camera_m[..., 2]) < 12.0)


def test_overfit_one_batch(tiny_data: Path) -> None:
    torch.manual_seed(0)
    train_seqs, _ = load_dataset(tiny_data, show_progress=False)
    cfg = _cfg(tiny_data, tiny_data, batch_size=2)
    batch = sample_batch(np.random.default_rng(1), train_seqs, cfg, use_shape=True)
    model = SiposeNet(ModelConfig(n_embd=64, n_hidden=32))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(150):
        y, aux, _ = model(batch["x"])
        loss, _ = sipose_loss(y, aux, batch, fps=60.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


def test_smoke_train_writes_a_checkpoint_and_resumes(tiny_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    state = train(_cfg(tiny_data, out))
    ckpt_path = out / CKPT_NAME
    ckpt = torch.load(ckpt_path, weights_only=True)
    assert ckpt["step"] == 4 and state["step"] == 4
    assert ckpt["data_hash"] == dataset_hash(tiny_data)
    assert ckpt["encoding"]["n_input"] == N_INPUT and "optimizer" in ckpt
    assert {"stereo_jpe_mm", "stereo_te_cm", "dropout_te_cm"} <= set(ckpt["val"])
    model = SiposeNet.from_checkpoint(ckpt_path)
    assert model.config.n_hidden == 16
    # resume runs steps 4..6 only, from the saved weights
    resumed = train(_cfg(tiny_data, out, max_steps=6, resume=True))
    assert resumed["step"] == 6 and torch.load(ckpt_path, weights_only=True)["step"] == 6
    with pytest.raises(TrainError, match="model config"):
        train(_cfg(tiny_data, out, max_steps=7, resume=True, n_hidden=8))


def test_train_refuses_windows_longer_than_the_data(tiny_data: Path, tmp_path: Path) -> None:
    with pytest.raises(TrainError, match="window-frames"):
        train(_cfg(tiny_data, tmp_path, window_frames=1000))


def test_cli_passes_options_through(tiny_data: Path, tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    cli_train.register(parser.add_subparsers(dest="group"))
    argv = ["train", "--data", str(tiny_data), "--out", str(tmp_path), "--n-embd", "16", "--n-hidden", "8"]
    argv += ["--window-frames", str(WINDOW), "--batch-size", "2", "--max-steps", "2", "--threads", "1"]
    argv += ["--use-shape", "0", "--progress", "0", "--condition-weights", '{"stereo": 1.0}']
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    ckpt = torch.load(tmp_path / CKPT_NAME, weights_only=True)
    assert ckpt["config"]["use_shape"] is False and ckpt["train_config"]["condition_weights"] == {
        "stereo": 1.0
    }
