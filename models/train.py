"""Train the fusion network (models/model.py) on the data set of `sipose dataset build` (models/dataset.py).

    python -m models.train [--data DIR] [--out DIR] [--max-minutes M] [--use-shape 0|1] [--resume] ...
    sipose train ...                       (the same, via edge/cli_train.py)

Every option is a field of `TrainConfig` below (the one defaults block; `--name-with-dashes`). Two stages
(`--stage`): "pose" trains the per-frame pose alone on batches of `batch_size` random frames (the pose loss;
a frame's camera absent with `extra_dropout_prob`); "joint" trains on windows with every loss, after a pose
stage with `--init OUT/best.pt --freeze-pose 1` (the shipped recipe, models/README.md). Window sampling:
random windows of `window_frames` from the training subjects' files; per window one keypoint condition drawn
by `condition_weights` (mostly `stereo` and `dropout`), then with `extra_dropout_prob` one more random camera
dropout segment (confidences -> 0) and with `imu_only_prob` no keypoints at all, so the model degrades
gracefully to the IMUs. Validation: fixed windows of the `VAL_SUBJECTS` (never trained on) in the `stereo`
and `dropout` conditions, logged as loss, JPE (mm, root-relative over 24 joints, a proxy of
edge.eval.metrics' JPE) and TE (cm, root position in the camera frame). The window's first frames start the
LSTMs from zero, as a live session does.

Checkpoints: `OUT/best.pt`, the one of the best validation JPE so far (stereo + dropout; what to export:
with 40 minutes of mocap the network memorises the training motions, so later is not better), and
`OUT/ckpt.pt`, the latest: model weights + ModelConfig, optimizer, step, elapsed time, the TrainConfig, the
encoding constants (edge.fusion.encoding.encoding_constants) and the data set hash (`dataset_hash`).
Saved every `ckpt_interval` steps and at the end; `--resume` continues from it (optimizer and step
included); `--init models/artifacts/NAME.pt` starts from the committed weights with a fresh optimizer (give
it a lower `--lr`: the schedule starts again). Deterministic for a seed: step k's batch comes from
np.random.default_rng([seed, k]). Each validation appends a line to `OUT/curve.jsonl` (step, elapsed_s,
this run's steps_per_s, the validation metrics): the validation curve, which the export copies into
NAME.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from edge.body.fk import forward_kinematics as fk_numpy
from edge.body.shape import BodyShape
from edge.errors import SiposeError
from edge.fusion.encoding import (
    T_HALF_RANGE_M,
    X_SLICES,
    Y_SLICES,
    FrameInputs,
    encode,
    encoding_constants,
    imu_rot_world_from_bone,
    targets,
)
from models.model import (
    ModelConfig,
    SiposeNet,
    forward_kinematics,
    offsets_from_bone_lengths,
    pose_loss,
    sipose_loss,
)
from models.model import y_rot_local as _y_rot_local

UNSEEN = "unseen"  # the encoded inputs of a sequence with the camera absent (Sequence.x)
INDEX_NAME = "index.json"
CKPT_NAME = "ckpt.pt"
BEST_NAME = "best.pt"  # the checkpoint of the best validation JPE so far (stereo + dropout): what to export
# Held-out validation subjects (CMU numbers), one per kind of source, none ever trained on: 02 (cgspeed
# MotionBuilder, own bone lengths), 39 (CMU ASF/AMC, own bone lengths), 94 (cgspeed Daz, Indian dance):
# about 13 % of the frames of the shared mocap. The evaluation set proper lives elsewhere (other subjects).
VAL_SUBJECTS: tuple[str, ...] = ("02", "39", "94")
VAL_CONDITIONS: tuple[str, ...] = ("stereo", "dropout")


class TrainError(SiposeError):
    """The data set is missing, empty or too short for the windows, or a checkpoint does not match."""


@dataclass(frozen=True)
class TrainConfig:
    # I/O
    data: str = ".cache/dataset"  # folder of `sipose dataset build` (npz files + index.json)
    out: str = "out/fusion"  # ckpt.pt goes here
    resume: bool = False  # continue from OUT/ckpt.pt
    init: str = ""  # start from these weights (a shipped NAME.pt or a ckpt.pt) with a fresh optimizer
    # "pose": the per-frame pose alone, on batches of `batch_size` random frames (the pose loss only);
    # "joint": windows and every loss. The shipped recipe: "pose", then "joint" from it with freeze_pose.
    stage: str = "joint"
    freeze_pose: int = 0  # 1: the MLP and the pose head are not trained (after a "pose" stage)
    # model (ModelConfig)
    n_embd: int = 512
    n_hidden: int = 128
    dropout: float = 0.0
    pose_per_frame: int = 1  # 1: the pose from the frame's features alone (ModelConfig.pose_per_frame)
    use_shape: int = 1  # 0: the no_shape ablation (mean body in, true body in the FK loss)
    # data
    window_frames: int = 180  # 3 s at 60 Hz
    batch_size: int = 32
    condition_weights: dict[str, float] = field(
        default_factory=lambda: {
            "stereo": 0.35,
            "dropout": 0.25,
            "noise5": 0.15,
            "noise15": 0.15,
            "ideal": 0.1,
        }
    )
    extra_dropout_prob: float = 0.3  # a window gets one more camera dropout segment
    extra_dropout_s: tuple[float, float] = (0.2, 2.5)  # its duration range
    imu_only_prob: float = 0.05  # a window without any keypoints
    # optimisation
    lr: float = 1e-3  # peak; linear warm-up, then cosine to lr / 10 over the step or time budget
    weight_decay: float = 0.0  # AdamW's (0.01 with dropout 0.2 did not stop a recurrent pose memorising)
    warmup_steps: int = 50
    grad_clip: float = 1.0
    max_steps: int = 100_000
    max_minutes: float = 0.0  # 0 = no time budget
    # logging, validation, checkpoints
    log_interval: int = 10
    eval_interval: int = 100
    ckpt_interval: int = 100
    val_windows: int = 64  # per validation condition
    seed: int = 1337
    threads: int = 2  # torch.set_num_threads
    device: str = "auto"  # auto: cuda when present, else cpu
    progress: bool = True


# ---------------------------------------------------------------------------------------------- data


def dataset_hash(data_dir: Path) -> str:
    """sha256 over index.json's config hash and every file's (name, input sha256, config hash)."""
    index = json.loads((Path(data_dir) / INDEX_NAME).read_text())
    digest = hashlib.sha256(index["config_hash"].encode())
    for rel in sorted(index["files"]):
        info = index["files"][rel]
        digest.update(f"{rel}\0{info['input_sha256']}\0{info['config_hash']}\n".encode())
    return digest.hexdigest()


@dataclass
class Sequence:
    """One npz, kept in memory; per condition its keypoints and camera pose."""

    rel: str
    subject: str
    fps: float
    imu_rot: np.ndarray  # (T, 6, 3, 3) world_from_bone (calibrated mounting)
    imu_acc: np.ndarray  # (T, 6, 3)
    bone_lengths_m: np.ndarray  # (23,)
    rot_local: np.ndarray  # (T, 24, 3, 3)
    root_pos_m: np.ndarray  # (T, 3) world
    contact: np.ndarray  # (T, 2) bool
    j_true_m: np.ndarray  # (T, 24, 3) true joints in the canonical root frame
    kp: dict[str, dict[str, np.ndarray]]  # condition -> p_c_m, p_r_m, conf, rot_cw, t_cw
    # condition (and UNSEEN) -> encoded x (T, N_INPUT): encoding is per frame, so a window is a slice and a
    # camera dropout inside it is the UNSEEN rows, the same numbers as encoding the window
    x: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.rot_local.shape[0]


def encode_sequence(seq: Sequence, use_shape: bool) -> Sequence:
    """`seq` with `x` filled: every condition's inputs and the camera-absent ones, encoded once."""
    n = seq.n_frames
    for cond, kp in list(seq.kp.items()) + [(UNSEEN, None)]:
        first = next(iter(seq.kp.values()))
        frames = FrameInputs(
            seq.imu_rot,
            seq.imu_acc,
            (kp or first)["rot_cw"],
            np.zeros((n, 17, 3)) if kp is None else kp["p_c_m"],
            np.zeros((n, 17, 3)) if kp is None else kp["p_r_m"],
            np.zeros((n, 17)) if kp is None else kp["conf"],
            seq.bone_lengths_m,
        )
        seq.x[cond] = encode(frames, use_shape=use_shape)
    return seq


def load_sequence(path: Path, rel: str, subject: str) -> Sequence:
    with np.load(path) as z:
        conditions = sorted({k[3:].rsplit("_conf", 1)[0] for k in z.files if k.endswith("_conf")})
        rot_local = z["rot_local"].astype(np.float64)
        shape = BodyShape(z["bone_lengths_m"])
        canonical = rot_local.copy()
        canonical[:, 0] = np.eye(3)
        j_true_m, _ = fk_numpy(canonical, shape)
        kp = {
            c: {
                "p_c_m": z[f"kp_{c}_p_c_m"],
                "p_r_m": z[f"kp_{c}_p_r_m"],
                "conf": z[f"kp_{c}_conf"],
                "rot_cw": z[f"kp_{c}_rot_camera_from_world"].astype(np.float64),
                "t_cw": z[f"kp_{c}_t_camera_from_world_m"].astype(np.float64),
            }
            for c in conditions
        }
        return Sequence(
            rel=rel,
            subject=subject,
            fps=float(z["fps"]),
            imu_rot=imu_rot_world_from_bone(
                z["imu_rot_world_from_sensor"], z["imu_rot_bone_from_sensor_calibrated"]
            ),
            imu_acc=z["imu_acc_world_mps2"],
            bone_lengths_m=z["bone_lengths_m"].astype(np.float64),
            rot_local=rot_local,
            root_pos_m=z["root_pos_m"].astype(np.float64),
            contact=z["contact"],
            j_true_m=j_true_m.astype(np.float32),
            kp=kp,
        )


def load_dataset(
    data_dir: Path, show_progress: bool = True, use_shape: bool = True
) -> tuple[list[Sequence], list[Sequence]]:
    """(train, val) sequences, encoded (`encode_sequence`); val = the files of VAL_SUBJECTS."""
    index_path = Path(data_dir) / INDEX_NAME
    if not index_path.is_file():
        raise TrainError(f"{index_path} does not exist; build the data set first: sipose dataset build")
    files = json.loads(index_path.read_text())["files"]
    if not files:
        raise TrainError(f"{index_path} lists no files")
    train, val = [], []
    for rel in tqdm(sorted(files), desc="loading", disable=not show_progress):
        info = files[rel]
        seq = load_sequence(Path(data_dir) / info["npz"], rel, str(info["subject"]))
        seq = encode_sequence(seq, use_shape)
        (val if seq.subject in VAL_SUBJECTS else train).append(seq)
    return train, val


def _window_batch(items: list[tuple[Sequence, int, str, np.ndarray]], window: int) -> dict[str, torch.Tensor]:
    """(sequence, start frame, condition, camera-seen mask (window,)) per window -> batch tensors."""
    x, y, rot_cam_root, j_true, bones, contact = [], [], [], [], [], []
    for seq, start, cond, seen in items:
        sl = slice(start, start + window)
        kp = seq.kp[cond]
        x.append(np.where(seen[:, None], seq.x[cond][sl], seq.x[UNSEEN][sl]))
        y.append(
            targets(seq.rot_local[sl], seq.root_pos_m[sl], seq.contact[sl], kp["rot_cw"], kp["t_cw"], seq.fps)
        )
        rot_cam_root.append(kp["rot_cw"] @ seq.rot_local[sl, 0])
        j_true.append(seq.j_true_m[sl])
        bones.append(seq.bone_lengths_m)
        contact.append(seq.contact[sl])
    x_t = torch.from_numpy(np.stack(x))  # (B, T, N_INPUT)
    return {
        "x": x_t,
        "y_true": torch.from_numpy(np.stack(y)),  # (B, T, N_OUTPUT)
        "rot_camera_from_root": torch.from_numpy(np.stack(rot_cam_root).astype(np.float32)),  # (B, T, 3, 3)
        "j_true_m": torch.from_numpy(np.stack(j_true)),  # (B, T, 24, 3)
        "offsets_m": offsets_from_bone_lengths(torch.from_numpy(np.stack(bones).astype(np.float32)))[:, None],
        "contact": torch.from_numpy(np.stack(contact).astype(np.float32)),  # (B, T, 2)
        "root_seen": x_t[..., X_SLICES["root_meas"].stop - 1] > 0,  # (B, T)
    }


def sample_batch(rng: np.random.Generator, seqs: list[Sequence], cfg: TrainConfig) -> dict[str, torch.Tensor]:
    """A training batch: random windows, conditions and extra dropouts (module docstring)."""
    window = cfg.window_frames
    weights = np.array([seq.n_frames - window + 1 for seq in seqs], dtype=np.float64)
    names = sorted(cfg.condition_weights)
    probs = np.array([cfg.condition_weights[c] for c in names])
    items = []
    for _ in range(cfg.batch_size):
        seq = seqs[rng.choice(len(seqs), p=weights / weights.sum())]
        start = int(rng.integers(0, seq.n_frames - window + 1))
        available = [i for i, c in enumerate(names) if c in seq.kp]
        p = probs[available] / probs[available].sum()
        cond = names[available[rng.choice(len(available), p=p)]]
        seen = np.ones(window, dtype=bool)
        if rng.random() < cfg.imu_only_prob:
            seen[:] = False
        elif rng.random() < cfg.extra_dropout_prob:
            n = int(rng.uniform(*cfg.extra_dropout_s) * seq.fps)
            begin = int(rng.integers(0, window))
            seen[begin : begin + n] = False
        items.append((seq, start, cond, seen))
    return _window_batch(items, window)


def sample_frames(
    rng: np.random.Generator, seqs: list[Sequence], cfg: TrainConfig
) -> dict[str, torch.Tensor]:
    """A batch of `batch_size` random single frames (the "pose" stage): any file, frame and condition, the
    camera absent with `extra_dropout_prob` (the pose must come from the pods then). As one-frame windows, so
    the loss and the model take them as they take windows."""
    weights = np.array([seq.n_frames for seq in seqs], dtype=np.float64)
    names = sorted(cfg.condition_weights)
    probs = np.array([cfg.condition_weights[c] for c in names])
    items = []
    for i in rng.choice(len(seqs), size=cfg.batch_size, p=weights / weights.sum()):
        seq = seqs[i]
        available = [k for k, c in enumerate(names) if c in seq.kp]
        cond = names[available[rng.choice(len(available), p=probs[available] / probs[available].sum())]]
        seen = np.array([rng.random() >= cfg.extra_dropout_prob])
        items.append((seq, int(rng.integers(0, seq.n_frames)), cond, seen))
    return _window_batch(items, 1)


def validation_batches(seqs: list[Sequence], cfg: TrainConfig) -> dict[str, dict[str, torch.Tensor]]:
    """Fixed windows of the validation subjects per VAL_CONDITIONS (the same every evaluation)."""
    window = cfg.window_frames
    seqs = [s for s in seqs if s.n_frames >= window]
    if not seqs:
        return {}
    rng = np.random.default_rng([cfg.seed, 999_999])
    weights = np.array([s.n_frames - window + 1 for s in seqs], dtype=np.float64)
    picks = [
        (seqs[i], int(rng.integers(0, seqs[i].n_frames - window + 1)))
        for i in rng.choice(len(seqs), size=cfg.val_windows, p=weights / weights.sum())
    ]
    out = {}
    for cond in VAL_CONDITIONS:
        items = [(s, start, cond, np.ones(window, dtype=bool)) for s, start in picks if cond in s.kp]
        if items:
            out[cond] = _window_batch(items, window)
    return out


# ------------------------------------------------------------------------------------------ training


def to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device) for k, v in batch.items()}


@torch.no_grad()
def evaluate(model: SiposeNet, batches: dict[str, dict[str, torch.Tensor]], fps: float) -> dict[str, float]:
    """Per validation condition: loss, JPE (mm, root-relative) and TE (cm) of the final output."""
    model.eval()
    out: dict[str, float] = {}
    for cond, batch in batches.items():
        y, aux, _ = model(batch["x"])
        loss, _ = sipose_loss(y, aux, batch, fps)
        pos_m = forward_kinematics(_y_rot_local(y), batch["offsets_m"])  # (B, T, 24, 3)
        jpe_mm = 1000.0 * (pos_m - batch["j_true_m"]).norm(dim=-1).mean()
        half = torch.as_tensor(T_HALF_RANGE_M, dtype=y.dtype, device=y.device)
        err = (y[..., Y_SLICES["root_pos"]] - batch["y_true"][..., Y_SLICES["root_pos"]]) * half
        out[f"{cond}_loss"] = float(loss)
        out[f"{cond}_jpe_mm"] = float(jpe_mm)
        out[f"{cond}_te_cm"] = float(100.0 * err.norm(dim=-1).mean())
        contact_pred = y[..., Y_SLICES["contact_logit"]] > 0
        true = batch["contact"] > 0.5
        tp = float((contact_pred & true).sum())
        out[f"{cond}_contact_f1"] = 2 * tp / max(2 * tp + float((contact_pred ^ true).sum()), 1.0)
    model.train()
    return out


def lr_at(cfg: TrainConfig, step: int, elapsed_s: float) -> float:
    """Linear warm-up, then cosine from lr to lr / 10 over the budget (steps or minutes) used up first."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = step / cfg.max_steps
    if cfg.max_minutes > 0:
        progress = max(progress, elapsed_s / (60.0 * cfg.max_minutes))
    return cfg.lr * (0.1 + 0.45 * (1.0 + math.cos(math.pi * min(progress, 1.0))))


CURVE_NAME = "curve.jsonl"


def _val_score(metrics: dict[str, float], pose_frozen: bool = False) -> float:
    """What `best.pt` minimises: the sum of the validation conditions' JPE (mm), or of their losses when
    the pose is frozen (then the JPE does not move); inf without them."""
    suffix = "_loss" if pose_frozen else "_jpe_mm"
    values = [v for k, v in metrics.items() if k.endswith(suffix)]
    return float(sum(values)) if values else math.inf


def _log_curve(out_dir: Path, state: dict, steps_run: int, run_s: float) -> None:
    """One line of OUT/curve.jsonl per validation: step, elapsed, this run's steps per second, the metrics."""
    line = {
        "step": state["step"],
        "elapsed_s": round(state["elapsed_s"], 1),
        "steps_per_s": round(steps_run / max(run_s, 1e-9), 3),
        **{k: round(v, 3) for k, v in state["val"].items()},
    }
    with open(out_dir / CURVE_NAME, "a") as f:
        f.write(json.dumps(line) + "\n")


def save_checkpoint(path: Path, model: SiposeNet, opt: torch.optim.Optimizer, state: dict) -> None:
    ckpt = model.checkpoint_dict() | {"optimizer": opt.state_dict()} | state
    tmp = path.with_suffix(".tmp")
    torch.save(ckpt, tmp)
    tmp.replace(path)


def train(cfg: TrainConfig) -> dict:
    """Run a training; returns the final checkpoint's state (step, elapsed_s, last val metrics)."""
    if cfg.stage not in ("pose", "joint"):
        raise TrainError(f"stage {cfg.stage!r}: expected pose or joint")
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    device = torch.device("cuda" if cfg.device == "auto" and torch.cuda.is_available() else "cpu")
    if cfg.device not in ("auto", "cpu"):
        device = torch.device(cfg.device)
    use_shape = bool(cfg.use_shape)
    out_dir = Path(cfg.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / CKPT_NAME
    data_hash = dataset_hash(Path(cfg.data))
    train_seqs, val_seqs = load_dataset(Path(cfg.data), cfg.progress, use_shape)
    train_seqs = [s for s in train_seqs if s.n_frames >= cfg.window_frames]
    if not train_seqs:
        raise TrainError(
            f"no training file in {cfg.data} has {cfg.window_frames} frames; lower --window-frames"
        )
    fps = train_seqs[0].fps
    if any(s.fps != fps for s in train_seqs + val_seqs):
        raise TrainError("the data set mixes frame rates; rebuild it")
    val_batches = {k: to_device(v, device) for k, v in validation_batches(val_seqs, cfg).items()}

    model_config = ModelConfig(
        n_embd=cfg.n_embd, n_hidden=cfg.n_hidden, dropout=cfg.dropout, use_shape=use_shape
    )
    model = SiposeNet(model_config).to(device)
    if cfg.freeze_pose:
        if model.pose_head is None:
            raise TrainError("--freeze-pose needs pose_per_frame")
        for param in [*model.mlp.parameters(), *model.pose_head.parameters()]:
            param.requires_grad_(False)
    trained = [param for param in model.parameters() if param.requires_grad]
    opt = torch.optim.AdamW(trained, lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, elapsed_before_s = 0, 0.0
    ckpt_init_from = ""
    if cfg.resume:
        if not ckpt_path.is_file():
            raise TrainError(f"--resume: {ckpt_path} does not exist")
        ckpt = torch.load(ckpt_path, map_location=device, weights_only=True)
        if ModelConfig.from_dict(ckpt["config"]) != model.config:
            raise TrainError(f"--resume: {ckpt_path} has model config {ckpt['config']}, not {model.config}")
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        ckpt_init_from = str(ckpt.get("init_from", ""))
        step, elapsed_before_s = int(ckpt["step"]), float(ckpt["elapsed_s"])
    elif cfg.init:
        init = torch.load(cfg.init, map_location=device, weights_only=True)
        if ModelConfig.from_dict(init["config"]) != model.config:
            raise TrainError(f"--init: {cfg.init} has model config {init['config']}, not {model.config}")
        model.load_state_dict(init["model"])
    print(
        f"{model.n_params() / 1e6:.2f} M parameters; {len(train_seqs)} train files "
        f"({sum(s.n_frames for s in train_seqs)} frames), {len(val_seqs)} val files; device {device}"
    )

    def state(metrics: dict[str, float]) -> dict:
        return {
            "step": step,
            "elapsed_s": elapsed_before_s + time.monotonic() - start_s,
            "train_config": dataclasses.asdict(cfg),
            "encoding": encoding_constants(),
            "data_hash": data_hash,
            "val": metrics,
            "init_from": cfg.init or (ckpt_init_from if cfg.resume else ""),
        }

    start_s = time.monotonic()
    step_before = step
    best_score = (
        _val_score(torch.load(out_dir / BEST_NAME, weights_only=True)["val"])
        if (cfg.resume and (out_dir / BEST_NAME).is_file())
        else math.inf
    )
    metrics: dict[str, float] = {}
    bar = tqdm(total=cfg.max_steps, initial=step, disable=not cfg.progress, desc="train")
    model.train()
    log_s = time.monotonic()
    while step < cfg.max_steps:
        elapsed_s = elapsed_before_s + time.monotonic() - start_s
        if cfg.max_minutes > 0 and elapsed_s >= 60.0 * cfg.max_minutes:
            break
        for group in opt.param_groups:
            group["lr"] = lr_at(cfg, step, elapsed_s)
        rng = np.random.default_rng([cfg.seed, step])
        if cfg.stage == "pose":
            batch = to_device(sample_frames(rng, train_seqs, cfg), device)
            y, aux, _ = model(batch["x"])
            loss, parts = pose_loss(y, batch)
        else:
            batch = to_device(sample_batch(rng, train_seqs, cfg), device)
            y, aux, _ = model(batch["x"])
            loss, parts = sipose_loss(y, aux, batch, fps)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trained, cfg.grad_clip)
        opt.step()
        step += 1
        bar.update(1)
        if step % cfg.log_interval == 0:
            bar.set_postfix(loss=f"{parts['total']:.3f}")
            keys = [k for k in ("phi", "t", "dt", "fc", "fs") if k in parts]
            ms = 1000.0 * (time.monotonic() - log_s) / cfg.log_interval
            log_s = time.monotonic()
            line = " ".join(f"{k} {parts[k]:.4f}" for k in keys)
            tqdm.write(f"step {step} {ms:.0f} ms/step loss {parts['total']:.4f} {line}")
        if val_batches and (step % cfg.eval_interval == 0):
            metrics = evaluate(model, val_batches, fps)
            tqdm.write(f"step {step} val " + " ".join(f"{k} {v:.2f}" for k, v in metrics.items()))
            _log_curve(out_dir, state(metrics), step - step_before, time.monotonic() - start_s)
            score = _val_score(metrics, bool(cfg.freeze_pose))
            if score < best_score:  # the network memorises the training motions: keep the best it was
                best_score = score
                save_checkpoint(out_dir / BEST_NAME, model, opt, state(metrics))
        if step % cfg.ckpt_interval == 0:
            save_checkpoint(ckpt_path, model, opt, state(metrics))
    bar.close()
    if val_batches:
        metrics = evaluate(model, val_batches, fps)
        print("final val " + " ".join(f"{k} {v:.2f}" for k, v in metrics.items()))
    final = state(metrics)
    save_checkpoint(ckpt_path, model, opt, final)
    print(f"saved {ckpt_path} at step {step}")
    return final


# ----------------------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One --option per TrainConfig field, typed by its default (dicts and tuples as JSON)."""
    for f in dataclasses.fields(TrainConfig):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        flag = "--" + f.name.replace("_", "-")
        if isinstance(default, bool):
            parser.add_argument(flag, type=_parse_bool, default=None, nargs="?", const=True, metavar="0|1")
        elif isinstance(default, (dict, tuple)):
            parser.add_argument(
                flag, type=json.loads, default=None, metavar="JSON", help=f"default {default}"
            )
        else:
            parser.add_argument(flag, type=type(default), default=None, help=f"default {default}")


def _parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes"):
        return True
    if text.lower() in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected 0 or 1, got {text!r}")


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    overrides = {}
    for f in dataclasses.fields(TrainConfig):
        value = getattr(args, f.name, None)
        if value is not None:
            overrides[f.name] = tuple(value) if isinstance(value, list) else value
    cfg = TrainConfig(**overrides)
    if set(cfg.condition_weights) - {"ideal", "noise5", "noise15", "stereo", "dropout"}:
        raise TrainError(f"condition_weights has unknown conditions: {sorted(cfg.condition_weights)}")
    return cfg


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m models.train", description=__doc__.split("\n")[0])
    add_arguments(parser)
    cfg = config_from_args(parser.parse_args(argv))
    try:
        train(cfg)
    except SiposeError as exc:
        print(f"error: {exc}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
