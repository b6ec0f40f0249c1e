"""The fusion network of "Stereo-Inertial Poser" (Sec. III-C), nanoGPT-plain: one config, one module.

One network, corrected geometry: an MLP over the frame's encoded inputs (edge.fusion.encoding: the pods,
the body-frame keypoints and the pose solved from them by edge.body.ik), ONE causal LSTM for what the past
frames tell, and linear heads. The pose is predicted as a correction of the geometric solution (rot6d =
the IK's 6D + the pose head's), from the frame's own MLP features (`pose_per_frame`: a recurrent pose
memorised the 40 minutes of training motion); T (a correction of the camera's root measurement), dT and the
foot contact come from a head over the LSTM and the features. So the network learns what the geometry gets
wrong (noise, hidden points, the spine and the collars) rather than the geometry itself. The paper's five
networks (TransNet, IENet, KENet, FusionNet, RefineNet) learn that geometry from data; with our 40 minutes of
mocap and CPU training they left the pose to the IMUs (models/README.md, "What each change did").

The paper uses Mamba blocks and says any causal temporal model works; onnxruntime's dynamic int8 quantises
the LSTM op (DESIGN.md).

`forward` runs whole windows (training); `step` runs one frame with ALL recurrent state in one tensor
(B, n_state), the function exported to ONNX. Both use the same LSTM, so they give the same numbers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from edge.body.shape import TEMPLATE_DIRECTIONS
from edge.body.skeleton import N_JOINTS, PARENTS
from edge.fusion.encoding import ENCODING_VERSION, N_INPUT, N_OUTPUT, X_SLICES, Y_SLICES

NETWORK_NAMES = ("fusion",)  # the recurrent networks, in state order


@dataclass
class ModelConfig:
    n_embd: int = 512  # MLP width (the pose's features, and the LSTM's input)
    n_hidden: int = 128  # LSTM hidden size
    dropout: float = 0.0  # on the MLP's features while training (0.2 did not keep a recurrent pose general)
    # the pose from the frame's own features alone (the LSTM then gives T, dT and the contact): a recurrent
    # pose head memorised the training motions (models/README.md, "What each change did")
    pose_per_frame: bool = True
    use_shape: bool = True  # False: the no_shape ablation (mean body in the inputs; true body in the loss)
    n_input: int = N_INPUT
    n_output: int = N_OUTPUT
    encoding_version: int = ENCODING_VERSION

    def __post_init__(self) -> None:
        assert self.n_embd > 0 and self.n_hidden > 0, (self.n_embd, self.n_hidden)
        assert 0.0 <= self.dropout < 1.0, self.dropout

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        assert not unknown, f"unknown ModelConfig keys {sorted(unknown)}"
        # configs written before these fields existed: no dropout (it has no weights), a recurrent pose
        return cls(**({"dropout": 0.0, "pose_per_frame": False} | d))


def sixd_to_matrix(sixd: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3), Gram-Schmidt as edge.body.rotations.sixd_to_matrix (columns c0, c1, c2)."""
    a, b = sixd[..., 0:3], sixd[..., 3:6]
    c0 = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    b = b - (c0 * b).sum(-1, keepdim=True) * c0
    c1 = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    c2 = torch.linalg.cross(c0, c1, dim=-1)
    return torch.stack([c0, c1, c2], dim=-1)


def offsets_from_bone_lengths(bone_lengths_m: torch.Tensor) -> torch.Tensor:
    """(..., 23) bone lengths -> (..., 24, 3) rest offsets (edge.body.shape.BodyShape.offsets_m)."""
    dirs = torch.as_tensor(
        np.array(TEMPLATE_DIRECTIONS), dtype=bone_lengths_m.dtype, device=bone_lengths_m.device
    )
    offsets = dirs * bone_lengths_m[..., None]  # (..., 23, 3)
    return torch.cat([torch.zeros_like(offsets[..., :1, :]), offsets], dim=-2)


def forward_kinematics(rot_local: torch.Tensor, offsets_m: torch.Tensor) -> torch.Tensor:
    """Joint positions (..., 24, 3), pelvis at 0, from rot_local (..., 24, 3, 3) and offsets (..., 24, 3).

    The semantics of edge.body.fk.forward_kinematics (joint 0's rotation is the root's; pass the identity for
    the canonical root frame); offsets broadcast against rot_local's leading dims.
    """
    rot_world = [rot_local[..., 0, :, :]]
    pos = [torch.zeros_like(rot_local[..., 0, :, 0])]
    for joint in range(1, N_JOINTS):
        parent = PARENTS[joint]
        pos.append(pos[parent] + (rot_world[parent] @ offsets_m[..., joint, :, None])[..., 0])
        rot_world.append(rot_world[parent] @ rot_local[..., joint, :, :])
    return torch.stack(pos, dim=-2)


class SiposeNet(nn.Module):
    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        assert config.n_input == N_INPUT and config.n_output == N_OUTPUT, "config from another encoding"
        assert config.encoding_version == ENCODING_VERSION, (config.encoding_version, ENCODING_VERSION)
        self.config = config
        self.mlp = nn.Sequential(
            nn.Linear(N_INPUT, config.n_embd),
            nn.ReLU(),
            nn.Dropout(config.dropout),
            nn.Linear(config.n_embd, config.n_embd),
            nn.ReLU(),
            nn.Dropout(config.dropout),
        )
        self.lstm = nn.LSTM(config.n_embd, config.n_hidden, batch_first=True)
        self.head = nn.Linear(config.n_hidden + config.n_embd, N_OUTPUT)
        # with pose_per_frame, the pose's correction comes from this head over the frame's features instead
        self.pose_head = nn.Linear(config.n_embd, Y_SLICES["rot6d"].stop) if config.pose_per_frame else None
        # start at the geometry: the heads' first outputs are small corrections
        for head in (self.head, self.pose_head):
            if head is not None:
                nn.init.normal_(head.weight, std=1e-3)
                nn.init.zeros_(head.bias)
        self.n_state = 2 * config.n_hidden
        # y's base: the IK's 6D for the pose, the camera's root measurement for T (both taken from x)
        base_idx = torch.full((N_OUTPUT,), -1, dtype=torch.long)
        base_idx[Y_SLICES["rot6d"]] = torch.arange(X_SLICES["ik"].start, X_SLICES["ik"].stop)
        base_idx[Y_SLICES["root_pos"]] = torch.arange(
            X_SLICES["root_meas"].start, X_SLICES["root_meas"].start + 3
        )
        self.register_buffer("base_idx", base_idx.clamp_min(0), persistent=False)
        self.register_buffer("base_mask", (base_idx >= 0).float(), persistent=False)

    def initial_state(self, batch: int) -> torch.Tensor:
        """(batch, n_state) zeros: the state at the start of a sequence."""
        return torch.zeros(batch, self.n_state, device=self.base_idx.device)

    def forward(
        self, x: torch.Tensor, state: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
        """x (B, T, N_INPUT), state (B, n_state) or None -> y (B, T, N_OUTPUT), aux, state (B, n_state)."""
        # no_shape: the shape block zeroed whatever the caller encoded (the IK and root_meas blocks carry the
        # bone lengths they were encoded with: encode(use_shape=False) gives the mean body's)
        if not self.config.use_shape:
            xs = X_SLICES["shape"]
            x = torch.cat([x[..., : xs.start], torch.zeros_like(x[..., xs]), x[..., xs.stop :]], dim=-1)
        if state is None:
            state = self.initial_state(x.shape[0])
        h, c = (s[None].contiguous() for s in state.split(self.config.n_hidden, dim=-1))
        feat = self.mlp(x)  # (B, T, n_embd)
        out, (h, c) = self.lstm(feat, (h, c))  # (B, T, n_hidden)
        base = x[..., self.base_idx] * self.base_mask  # (B, T, N_OUTPUT)
        delta = self.head(torch.cat([out, feat], dim=-1))
        if self.pose_head is not None:
            pose = Y_SLICES["rot6d"]
            delta = torch.cat([self.pose_head(feat), delta[..., pose.stop :]], dim=-1)
        y = base + delta
        return y, {"base": base}, torch.cat([h[0], c[0]], dim=-1)

    def step(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One frame: x (B, N_INPUT), state (B, n_state) -> y (B, N_OUTPUT), state (B, n_state)."""
        y, _, state = self.forward(x[:, None, :], state)
        return y[:, 0, :], state

    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def checkpoint_dict(self) -> dict:
        """Weights + config: what `from_checkpoint` needs (train.py adds optimizer, step, data hash)."""
        return {"model": self.state_dict(), "config": asdict(self.config)}

    @classmethod
    def from_checkpoint(cls, path: str | Path, map_location: str = "cpu") -> SiposeNet:
        """Rebuild the model a checkpoint (train.py's ckpt.pt or an exported NAME.pt) was saved from."""
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
        model = cls(ModelConfig.from_dict(ckpt["config"]))
        model.load_state_dict(ckpt["model"])
        model.eval()
        return model


def y_rot_local(y: torch.Tensor) -> torch.Tensor:
    """(..., N_OUTPUT) -> (..., 24, 3, 3) local rotations, joint 0 the identity (the canonical root frame)."""
    r6 = y[..., Y_SLICES["rot6d"]].unflatten(-1, (N_JOINTS - 1, 6))
    rot = sixd_to_matrix(r6)  # (..., 23, 3, 3)
    eye = torch.eye(3, dtype=y.dtype, device=y.device).expand(rot.shape[:-3] + (1, 3, 3))
    return torch.cat([eye, rot], dim=-3)


# Loss weights: the paper's (Sec. III-C-3), except the contact's: the paper's lambda_fc 0.001 left the contact
# output flat at 0.5 after 1,733 CPU steps (models/README.md); 1.0 makes it a classifier.
LAMBDA_PHI, LAMBDA_FK, LAMBDA_T, LAMBDA_DT = 20.0, 2.5, 5.0, 5.0
LAMBDA_FC, LAMBDA_FS, LAMBDA_JK = 1.0, 100.0, 50.0
FOOT_JOINTS = (10, 11)


def _sq(a: torch.Tensor, dims: int) -> torch.Tensor:
    """Sum of squares over the last `dims` dims, mean over the rest."""
    return a.square().flatten(-dims).sum(-1).mean()


def _translation_losses(
    pos_y: torch.Tensor, vel_y: torch.Tensor, y_true: torch.Tensor, fps: float, mask: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """L_T (m^2) and L_dT ((m/s)^2) of T, dT in y's scaling (B, T, 3); `mask` (B, T)
    limits L_T to the frames where the camera measured the root (in a dropout T cannot be known)."""
    from edge.fusion.encoding import T_HALF_RANGE_M, VEL_SCALE_MPS

    half = torch.as_tensor(T_HALF_RANGE_M, dtype=pos_y.dtype, device=pos_y.device)
    pos_m, vel_mps = pos_y * half, vel_y * VEL_SCALE_MPS
    true_pos_m = y_true[..., Y_SLICES["root_pos"]] * half
    true_vel_mps = y_true[..., Y_SLICES["root_vel"]] * VEL_SCALE_MPS
    err_t = (pos_m - true_pos_m).square().sum(-1)  # (B, T)
    err_dt = (vel_mps - true_vel_mps).square().sum(-1)
    if mask is None:
        return err_t.mean(), err_dt.mean()
    w = mask.to(err_t.dtype)
    return (err_t * w).sum() / w.sum().clamp_min(1.0), err_dt.mean()


def _pose_terms(
    y: torch.Tensor, batch: dict[str, torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L_rot over joints 1..23, L_FK, the posed joints (B, T, 24, 3) in the root frame) of y's pose."""
    rot = y_rot_local(y)  # (B, T, 24, 3, 3)
    rot_true = y_rot_local(batch["y_true"])
    pos_m = forward_kinematics(rot, batch["offsets_m"])
    return _sq(rot[:, :, 1:] - rot_true[:, :, 1:], 3), _sq(pos_m - batch["j_true_m"], 2), pos_m


def pose_loss(y: torch.Tensor, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
    """The pose term alone, LAMBDA_PHI (L_rot + LAMBDA_FK L_FK): the per-frame pose stage of train.py."""
    l_rot, l_fk, _ = _pose_terms(y, batch)
    phi = l_rot + LAMBDA_FK * l_fk
    total = LAMBDA_PHI * phi
    return total, {"phi": float(phi.detach()), "total": float(total.detach())}


def sipose_loss(
    y: torch.Tensor, aux: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], fps: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's losses of the output y (B, T, N_OUTPUT), weighted; returns (total, the parts unweighted).

    batch: y_true (B, T, N_OUTPUT) from encoding.targets, rot_camera_from_root (B, T, 3, 3) true,
    j_true_m (B, T, 24, 3) true root-frame joints, offsets_m (B, 1, 24, 3) of the subject's shape,
    contact (B, T, 2) float, root_seen (B, T) bool (the camera measured the root). Deviations: the
    foot-skating term weighs by the TRUE contact (the paper: the predicted q), so the network cannot lower
    L_fs by predicting no contact; L_T counts only where the camera saw the root.
    """
    from edge.fusion.encoding import VEL_SCALE_MPS

    y_true = batch["y_true"]
    l_rot, l_fk, pos_m = _pose_terms(y, batch)
    l_t, l_dt = _translation_losses(
        y[..., Y_SLICES["root_pos"]], y[..., Y_SLICES["root_vel"]], y_true, fps, batch["root_seen"]
    )
    logits = y[..., Y_SLICES["contact_logit"]]
    l_fc = (
        nn.functional.binary_cross_entropy_with_logits(logits, batch["contact"], reduction="none")
        .sum(-1)
        .mean()
    )
    # Foot skating: a planted foot stays put in the camera frame: R_t f_t - R_{t-1} f_{t-1} + dT_t / fps = 0
    feet_cam = (batch["rot_camera_from_root"][:, :, None] @ pos_m[:, :, list(FOOT_JOINTS), :, None])[..., 0]
    step_m = y[:, 1:, None, Y_SLICES["root_vel"]] * (VEL_SCALE_MPS / fps)  # (B, T-1, 1, 3)
    slide = (feet_cam[:, 1:] - feet_cam[:, :-1] + step_m).square().sum(-1)  # (B, T-1, 2)
    l_fs = (batch["contact"][:, 1:] * slide).sum(-1).mean()
    jerk = pos_m[:, 3:] - 3 * pos_m[:, 2:-1] + 3 * pos_m[:, 1:-2] - pos_m[:, :-3]
    l_jk = _sq(jerk, 2)
    parts = {"phi": l_rot + LAMBDA_FK * l_fk, "t": l_t, "dt": l_dt, "fc": l_fc, "fs": l_fs, "jk": l_jk}
    weights = {
        "phi": LAMBDA_PHI,
        "t": LAMBDA_T,
        "dt": LAMBDA_DT,
        "fc": LAMBDA_FC,
        "fs": LAMBDA_FS,
        "jk": LAMBDA_JK,
    }
    total = sum(weights[k] * v for k, v in parts.items())
    out = {k: float(v.detach()) for k, v in parts.items()}
    out["total"] = float(total.detach())
    return total, out
