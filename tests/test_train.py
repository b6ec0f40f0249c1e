"""models/train.py on a tiny data set built from two real BVH files: encoded sequences and windows, camera
dropouts, overfit, smoke train with its curve, resume, CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from test_dataset_build import make_tiny_mocap  # noqa: E402

from edge import cli_train  # noqa: E402
from edge.fusion.encoding import N_INPUT, N_OUTPUT, X_SLICES, FrameInputs, decode, encode, targets  # noqa: E402
from models.dataset import DatasetSettings, build_dataset  # noqa: E402
from models.model import ModelConfig, SiposeNet, sipose_loss  # noqa: E402
from models.train import (  # noqa: E402
    BEST_NAME,
    CKPT_NAME,
    CURVE_NAME,
    UNSEEN,
    Sequence,
    TrainConfig,
    TrainError,
    _window_batch,
    dataset_hash,
    load_dataset,
    sample_batch,
    sample_frames,
    train,
)

WINDOW = 30  # the tiny files hold about 45 frames at 60 Hz
VAL_KEYS = {f"{c}_{m}" for c in ("stereo", "dropout") for m in ("loss", "jpe_mm", "te_cm", "contact_f1")}


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("train")
    out = root / "data"
    settings = DatasetSettings(seed=3, conditions=("stereo", "dropout"))
    build_dataset(make_tiny_mocap(root), out, settings, progress=False, log=lambda msg: None)
    return out


@pytest.fixture(scope="module")
def tiny_seqs(tiny_data: Path) -> tuple[list[Sequence], list[Sequence]]:
    return load_dataset(tiny_data, show_progress=False)


def _cfg(data: Path, out: Path, **kw: object) -> TrainConfig:
    base = dict(
        data=str(data), out=str(out), n_embd=32, n_hidden=16, window_frames=WINDOW, batch_size=4,
        max_steps=4, log_interval=2, eval_interval=2, ckpt_interval=2, val_windows=2, threads=1,
        progress=False, condition_weights={"stereo": 0.5, "dropout": 0.5},
    )  # fmt: skip
    return TrainConfig(**(base | kw))


def _encode_window(
    seq: Sequence, cond: str, start: int, seen: np.ndarray, use_shape: bool = True
) -> np.ndarray:
    """The window encoded from scratch, the camera's confidences 0 where `seen` is False."""
    sl = slice(start, start + WINDOW)
    kp = seq.kp[cond]
    conf = np.where(seen[:, None], kp["conf"][sl], 0.0)
    frames = FrameInputs(
        seq.imu_rot[sl],
        seq.imu_acc[sl],
        kp["rot_cw"],
        kp["p_c_m"][sl],
        kp["p_r_m"][sl],
        conf,
        seq.bone_lengths_m,
    )
    return encode(frames, use_shape=use_shape)


def test_split_is_by_subject_and_batches_are_well_formed(
    tiny_data: Path, tiny_seqs: tuple[list[Sequence], list[Sequence]]
) -> None:
    train_seqs, val_seqs = tiny_seqs
    assert {s.subject for s in train_seqs} == {"16"} and {s.subject for s in val_seqs} == {"02"}
    # every sequence is encoded once per condition and without the camera, frame for frame
    for seq in train_seqs + val_seqs:
        assert set(seq.x) == {"stereo", "dropout", UNSEEN}
        assert all(x.shape == (seq.n_frames, N_INPUT) and x.dtype == np.float32 for x in seq.x.values())
        assert np.all(seq.x[UNSEEN][:, X_SLICES["kp_conf"]] == 0.0)
        assert np.all(seq.x[UNSEEN][:, X_SLICES["root_meas"]] == 0.0)
    cfg = _cfg(tiny_data, tiny_data, imu_only_prob=0.5)
    batch = sample_batch(np.random.default_rng(0), train_seqs, cfg)
    assert batch["x"].shape == (4, WINDOW, N_INPUT) and batch["y_true"].shape == (4, WINDOW, N_OUTPUT)
    assert batch["root_seen"].shape == (4, WINDOW) and batch["root_seen"].dtype == torch.bool
    assert torch.isfinite(batch["x"]).all()
    # the same seed and step give the same batch
    again = sample_batch(np.random.default_rng(0), train_seqs, cfg)
    torch.testing.assert_close(again["x"], batch["x"], atol=0, rtol=0)
    # targets are the truth: the decoded root lies in the camera's box
    out = decode(batch["y_true"].numpy())
    assert np.all(np.abs(out.root_pos_camera_m[..., 2]) < 12.0)
    # imu_only windows have no keypoints and no root measurement at all
    dark = sample_batch(np.random.default_rng(0), train_seqs, _cfg(tiny_data, tiny_data, imu_only_prob=1.0))
    assert torch.all(dark["x"][..., X_SLICES["kp_conf"]] == 0) and not dark["root_seen"].any()
    assert torch.all(dark["x"][..., X_SLICES["ik_seen"]] == 0)


def test_windows_are_slices_of_the_encoding(tiny_seqs: tuple[list[Sequence], list[Sequence]]) -> None:
    seq = tiny_seqs[0][0]
    start = seq.n_frames - WINDOW - 3
    seen = np.ones(WINDOW, dtype=bool)
    batch = _window_batch([(seq, start, "stereo", seen)], WINDOW)
    x = batch["x"][0].numpy()
    np.testing.assert_array_equal(x, seq.x["stereo"][start : start + WINDOW])
    # encoding once per sequence = encoding the window (encode is per frame)
    np.testing.assert_allclose(x, _encode_window(seq, "stereo", start, seen), atol=1e-6)
    kp = seq.kp["stereo"]
    sl = slice(start, start + WINDOW)
    y_true = targets(
        seq.rot_local[sl], seq.root_pos_m[sl], seq.contact[sl], kp["rot_cw"], kp["t_cw"], seq.fps
    )
    np.testing.assert_array_equal(batch["y_true"][0].numpy(), y_true)
    np.testing.assert_array_equal(batch["root_seen"][0].numpy(), x[:, X_SLICES["root_meas"].stop - 1] > 0)


def test_a_camera_dropout_in_a_window_takes_the_unseen_rows(
    tiny_seqs: tuple[list[Sequence], list[Sequence]],
) -> None:
    seq = tiny_seqs[0][0]
    start = 4
    seen = np.ones(WINDOW, dtype=bool)
    seen[8:19] = False
    all_seen = np.ones(WINDOW, dtype=bool)
    batch = _window_batch([(seq, start, "stereo", seen), (seq, start, "stereo", all_seen)], WINDOW)
    x = batch["x"][0].numpy()
    sl = np.arange(start, start + WINDOW)
    np.testing.assert_array_equal(x[seen], seq.x["stereo"][sl[seen]])
    np.testing.assert_array_equal(x[~seen], seq.x[UNSEEN][sl[~seen]])
    assert np.abs(x[~seen] - seq.x["stereo"][sl[~seen]]).max() > 0.01  # the dropout did change them
    # the same numbers as encoding the window with the camera's confidences 0 on those frames
    np.testing.assert_allclose(x, _encode_window(seq, "stereo", start, seen), atol=1e-6)
    # no root measurement and no shaped IK in the dropout; the truth is the same either way
    assert not batch["root_seen"][0, torch.from_numpy(~seen)].any()
    assert batch["root_seen"][1].all()
    assert np.all(x[~seen][:, X_SLICES["ik_seen"]] == 0.0)
    torch.testing.assert_close(batch["y_true"][0], batch["y_true"][1], atol=0, rtol=0)
    # every condition's dropout rows are its own camera's (UNSEEN is encoded once, with one camera pose)
    for cond in seq.kp:
        x_cond = _window_batch([(seq, start, cond, seen)], WINDOW)["x"][0].numpy()
        np.testing.assert_allclose(x_cond, _encode_window(seq, cond, start, seen), atol=1e-6, err_msg=cond)


def test_use_shape_false_encodes_the_mean_body(
    tiny_data: Path, tiny_seqs: tuple[list[Sequence], list[Sequence]]
) -> None:
    mean_train, _ = load_dataset(tiny_data, show_progress=False, use_shape=False)
    seq, seq_mean = tiny_seqs[0][0], mean_train[0]
    assert np.all(seq_mean.x["stereo"][:, X_SLICES["shape"]] == 0.0)
    assert np.abs(seq.x["stereo"][:, X_SLICES["shape"]]).max() > 0.01  # a subject's own bone lengths
    seen = np.ones(WINDOW, dtype=bool)
    np.testing.assert_allclose(
        seq_mean.x["stereo"][:WINDOW], _encode_window(seq, "stereo", 0, seen, use_shape=False), atol=1e-6
    )


def test_overfit_one_batch(tiny_data: Path, tiny_seqs: tuple[list[Sequence], list[Sequence]]) -> None:
    torch.manual_seed(0)
    train_seqs, _ = tiny_seqs
    cfg = _cfg(tiny_data, tiny_data, batch_size=2)
    batch = sample_batch(np.random.default_rng(1), train_seqs, cfg)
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


def _curve(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / CURVE_NAME).read_text().splitlines()]


def test_smoke_train_writes_a_checkpoint_and_a_curve_and_resumes(tiny_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    state = train(_cfg(tiny_data, out))
    ckpt_path = out / CKPT_NAME
    ckpt = torch.load(ckpt_path, weights_only=True)
    assert ckpt["step"] == 4 and state["step"] == 4
    assert ckpt["data_hash"] == dataset_hash(tiny_data)
    assert ckpt["encoding"]["n_input"] == N_INPUT and "optimizer" in ckpt
    assert VAL_KEYS <= set(ckpt["val"])
    assert all(0.0 <= ckpt["val"][f"{c}_contact_f1"] <= 1.0 for c in ("stereo", "dropout"))
    model = SiposeNet.from_checkpoint(ckpt_path)
    assert model.config.n_hidden == 16
    # one curve line per validation (eval_interval 2: steps 2 and 4)
    curve = _curve(out)
    assert [line["step"] for line in curve] == [2, 4]
    for line in curve:
        assert VAL_KEYS <= set(line) and line["steps_per_s"] > 0 and line["elapsed_s"] >= 0
        assert all(np.isfinite(line[k]) for k in VAL_KEYS)
    assert curve[0]["elapsed_s"] <= curve[1]["elapsed_s"]
    # resume runs steps 4..6 only, from the saved weights, and appends to the curve
    resumed = train(_cfg(tiny_data, out, max_steps=6, resume=True))
    assert resumed["step"] == 6 and torch.load(ckpt_path, weights_only=True)["step"] == 6
    curve = _curve(out)
    assert [line["step"] for line in curve] == [2, 4, 6]
    assert curve[2]["steps_per_s"] > 0 and curve[2]["elapsed_s"] >= curve[1]["elapsed_s"]
    # best.pt holds the validation with the lowest JPE sum of the curve so far
    best = torch.load(out / BEST_NAME, weights_only=True)
    scores = [sum(v for k, v in line.items() if k.endswith("_jpe_mm")) for line in curve]
    assert best["step"] == curve[int(np.argmin(scores))]["step"]
    # --init starts from committed weights (a NAME.pt-like dict: weights + config) with a fresh optimizer
    weights_only = out / "weights.pt"
    torch.save(SiposeNet.from_checkpoint(ckpt_path).checkpoint_dict(), weights_only)
    fresh = train(_cfg(tiny_data, tmp_path / "init", max_steps=2, init=str(weights_only)))
    assert fresh["step"] == 2 and fresh["init_from"] == str(weights_only)
    with pytest.raises(TrainError, match="model config"):
        train(_cfg(tiny_data, out, max_steps=7, resume=True, n_hidden=8))
    with pytest.raises(TrainError, match="--init"):
        train(_cfg(tiny_data, tmp_path / "init2", max_steps=2, init=str(weights_only), n_hidden=8))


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


def test_the_two_stage_recipe_pose_per_frame_then_the_rest_with_the_pose_frozen(
    tiny_data: Path, tmp_path: Path
) -> None:
    """Stage "pose" trains the pose on random single frames (its loss falls); stage "joint" from it with
    freeze_pose leaves the MLP and the pose head exactly as they were and trains the LSTM and its head."""
    pose = train(_cfg(tiny_data, tmp_path / "pose", stage="pose", batch_size=64, max_steps=30, lr=3e-3))
    assert pose["step"] == 30
    start = SiposeNet.from_checkpoint(tmp_path / "pose" / BEST_NAME)
    joint = train(
        _cfg(
            tiny_data, tmp_path / "joint", init=str(tmp_path / "pose" / BEST_NAME), freeze_pose=1, max_steps=4
        )
    )
    assert joint["step"] == 4
    end = SiposeNet.from_checkpoint(tmp_path / "joint" / CKPT_NAME)
    for name, value in start.state_dict().items():
        same = torch.equal(value, end.state_dict()[name])
        assert same == name.startswith(("mlp.", "pose_head.")), name  # frozen exactly, the rest trained
    rng = np.random.default_rng(0)
    seqs, _ = load_dataset(tiny_data, show_progress=False)
    cfg = _cfg(tiny_data, tmp_path, batch_size=8)
    frames = sample_frames(rng, seqs, cfg)
    assert frames["x"].shape == (8, 1, N_INPUT) and frames["root_seen"].shape == (8, 1)
    with pytest.raises(TrainError, match="stage"):
        train(_cfg(tiny_data, tmp_path / "bad", stage="frames"))
