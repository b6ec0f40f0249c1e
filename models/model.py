"""The fusion network of "Stereo-Inertial Poser" (Sec. III-C), nanoGPT-plain: one config, one module.

Five small networks, each an MLP then ONE causal LSTM then a linear head (the paper uses Mamba blocks and says
any causal temporal model works; onnxruntime's dynamic int8 quantises the LSTM op, DESIGN.md):

    TransNet   9 trunk keypoints of p_C (PE) + conf          -> T, dT (initial, camera frame)
    IENet      pelvis-frame IMU (6D rotations, PE of acc)    -> J_IMU (24 x 3, root frame, m)
    KENet      p_R normalised (PE) + conf                    -> J_VIS (24 x 3, root frame, m)
    FusionNet  J_IMU, J_VIS, conf, shape, T, dT (PE), IMU    -> y (pose 6D, T, dT, contact logits);
                                                                T, dT as corrections to TransNet's
    RefineNet  FusionNet's y, conf, shape                    -> y = y_fusion + a residual

Inputs and outputs are encoded by edge.fusion.encoding (x (B, T, N_INPUT) -> y (B, T, N_OUTPUT)). Deviation
from the paper: J_IMU / J_VIS enter FusionNet raw (metres, about [-1, 1]) rather than positional-encoded,
which would add 1152 inputs to the widest layer; T and dT get both raw and PE.

`forward` runs whole windows (training); `step` runs one frame with ALL recurrent state in one tensor
(B, n_state), the function exported to ONNX. Both use the same LSTMs, so they give the same numbers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from edge.body.shape import TEMPLATE_DIRECTIONS
from edge.body.skeleton import N_JOINTS, PARENTS
from edge.fusion.encoding import ENCODING_VERSION, N_INPUT, N_OUTPUT, PE_WIDTH, X_SLICES, Y_SLICES

N_KP = 17
N_J = N_JOINTS * 3  # a joint-position vector, flattened
NETWORK_NAMES = ("trans", "ie", "ke", "fusion", "refine")


@dataclass
class ModelConfig:
    n_embd: int = 256  # MLP width in front of each LSTM
    n_hidden: int = 128  # LSTM hidden size, per network
    use_shape: bool = True  # False: the shape block is zeroed (the mean body), the no_shape ablation
    n_input: int = N_INPUT
    n_output: int = N_OUTPUT
    encoding_version: int = ENCODING_VERSION

    def __post_init__(self) -> None:
        assert self.n_embd > 0 and self.n_hidden > 0, (self.n_embd, self.n_hidden)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        assert not unknown, f"unknown ModelConfig keys {sorted(unknown)}"
        return cls(**d)


def positional_encoding(u: torch.Tensor) -> torch.Tensor:
    """(..., D) -> (..., D * 8): the torch twin of edge.fusion.encoding.positional_encoding, flattened."""
    freqs = torch.pi * 2.0 ** torch.arange(PE_WIDTH, dtype=u.dtype, device=u.device)  # (4,)
    arg = u[..., None] * freqs  # (..., D, 4)
    return torch.cat([torch.sin(arg), torch.cos(arg)], dim=-1).flatten(-2)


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


class Net(nn.Module):
    """MLP (n_in -> n_embd -> n_hidden, ReLU) -> one causal LSTM (n_hidden) -> linear head."""

    def __init__(self, n_in: int, n_out: int, config: ModelConfig) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(n_in, config.n_embd), nn.ReLU(), nn.Linear(config.n_embd, config.n_hidden), nn.ReLU()
        )
        self.lstm = nn.LSTM(config.n_hidden, config.n_hidden, batch_first=True)
        self.head = nn.Linear(config.n_hidden, n_out)

    def forward(
        self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        # x (B, T, n_in); h, c (1, B, H)
        out, (h, c) = self.lstm(self.mlp(x), (h, c))  # (B, T, H)
        return self.head(out), h, c


class SiposeNet(nn.Module):
    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        assert config.n_input == N_INPUT and config.n_output == N_OUTPUT, "config from another encoding"
        assert config.encoding_version == ENCODING_VERSION, (config.encoding_version, ENCODING_VERSION)
        self.config = config
        xs = X_SLICES
        self.n_imu = xs["imu_acc"].stop - xs["imu_rot"].start  # imu_rot + imu_root_cam + imu_acc
        n_trunk = xs["trunk"].stop - xs["trunk"].start
        n_kp = xs["kp"].stop - xs["kp"].start
        n_shape = xs["shape"].stop - xs["shape"].start
        n_fusion_in = 2 * N_J + N_KP + n_shape + 6 + 6 * 2 * PE_WIDTH + self.n_imu
        self.trans = Net(n_trunk, 6, config)
        self.ie = Net(self.n_imu, N_J, config)
        self.ke = Net(n_kp, N_J, config)
        self.fusion = Net(n_fusion_in, N_OUTPUT, config)
        self.refine = Net(N_OUTPUT + N_KP + n_shape, N_OUTPUT, config)
        self.n_state = 2 * len(NETWORK_NAMES) * config.n_hidden
        # The keypoint confidences sit at every 25th value of the kp block: gather them once.
        conf_idx = xs["kp"].start + np.arange(N_KP) * (3 * 2 * PE_WIDTH + 1) + 3 * 2 * PE_WIDTH
        self.register_buffer("conf_idx", torch.as_tensor(conf_idx, dtype=torch.long), persistent=False)

    def initial_state(self, batch: int) -> torch.Tensor:
        """(batch, n_state) zeros: the state at the start of a sequence."""
        return torch.zeros(batch, self.n_state, device=self.conf_idx.device)

    def _split_state(self, state: torch.Tensor) -> list[torch.Tensor]:
        # (B, n_state) -> 10 tensors (1, B, H): h, c of each network in NETWORK_NAMES order
        return [s[None].contiguous() for s in state.split(self.config.n_hidden, dim=-1)]

    def forward(
        self, x: torch.Tensor, state: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], torch.Tensor]:
        """x (B, T, N_INPUT), state (B, n_state) or None -> y (B, T, N_OUTPUT), aux, state (B, n_state)."""
        xs = X_SLICES
        if not self.config.use_shape:  # the mean body, whatever the caller encoded
            x = torch.cat([x[..., : xs["shape"].start], torch.zeros_like(x[..., xs["shape"]])], dim=-1)
        if state is None:
            state = self.initial_state(x.shape[0])
        hc = self._split_state(state)
        imu = x[..., xs["imu_rot"].start : xs["imu_acc"].stop]  # (B, T, 180)
        conf = x[..., self.conf_idx]  # (B, T, 17)
        shape = x[..., xs["shape"]]  # (B, T, 23)
        out_state = []

        t_init, h, c = self.trans(x[..., xs["trunk"]], hc[0], hc[1])  # (B, T, 6): T, dT (y's scaling)
        out_state += [h, c]
        j_imu, h, c = self.ie(imu, hc[2], hc[3])  # (B, T, 72) m, root frame
        out_state += [h, c]
        j_vis, h, c = self.ke(x[..., xs["kp"]], hc[4], hc[5])  # (B, T, 72)
        out_state += [h, c]
        # T, dT scaled to about [-1, 1]; PE wants [0, 1]
        fusion_in = torch.cat(
            [j_imu, j_vis, conf, shape, t_init, positional_encoding(0.5 * (t_init + 1.0)), imu], dim=-1
        )
        y_fusion, h, c = self.fusion(fusion_in, hc[6], hc[7])  # (B, T, N_OUTPUT)
        out_state += [h, c]
        # FusionNet's T and dT are corrections to TransNet's (a residual: T is mostly the trunk's position)
        root = slice(Y_SLICES["root_pos"].start, Y_SLICES["root_vel"].stop)
        y_fusion = torch.cat(
            [y_fusion[..., : root.start], y_fusion[..., root] + t_init, y_fusion[..., root.stop :]], dim=-1
        )
        delta, h, c = self.refine(torch.cat([y_fusion, conf, shape], dim=-1), hc[8], hc[9])
        out_state += [h, c]
        y = y_fusion + delta
        aux = {
            "j_imu": j_imu,
            "j_vis": j_vis,
            "t_init": t_init[..., 0:3],  # Y_SLICES["root_pos"] scaling
            "dt_init": t_init[..., 3:6],  # Y_SLICES["root_vel"] scaling
            "y_fusion": y_fusion,
        }
        return y, aux, torch.cat([s[0] for s in out_state], dim=-1)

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


# Loss weights: the paper's (Sec. III-C-3). LAMBDA_J weighs the J_IMU / J_VIS supervision like the final
# pose's FK term (LAMBDA_PHI * LAMBDA_FK): the paper gives L2 losses for them but no weight.
LAMBDA_PHI, LAMBDA_FK, LAMBDA_T, LAMBDA_DT = 20.0, 2.5, 5.0, 5.0
LAMBDA_FC, LAMBDA_FS, LAMBDA_JK = 0.001, 100.0, 50.0
LAMBDA_J = LAMBDA_PHI * LAMBDA_FK
FOOT_JOINTS = (10, 11)


def _sq(a: torch.Tensor, dims: int) -> torch.Tensor:
    """Sum of squares over the last `dims` dims, mean over the rest."""
    return a.square().flatten(-dims).sum(-1).mean()


def _translation_losses(
    pos_y: torch.Tensor, vel_y: torch.Tensor, y_true: torch.Tensor, fps: float, mask: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """L_T (m^2) and the cycle-consistent L_dT ((m/s)^2) of T, dT in y's scaling (B, T, 3)."""
    from edge.fusion.encoding import T_HALF_RANGE_M, VEL_SCALE_MPS

    half = torch.as_tensor(T_HALF_RANGE_M, dtype=pos_y.dtype, device=pos_y.device)
    pos_m, vel_mps = pos_y * half, vel_y * VEL_SCALE_MPS
    true_pos_m = y_true[..., Y_SLICES["root_pos"]] * half
    true_vel_mps = y_true[..., Y_SLICES["root_vel"]] * VEL_SCALE_MPS
    err_t = (pos_m - true_pos_m).square().sum(-1)  # (B, T)
    err_dt = (vel_mps - true_vel_mps).square().sum(-1)
    cycle = torch.zeros_like(err_dt)
    cycle[:, 1:] = (vel_mps[:, 1:] - (pos_m[:, 1:] - pos_m[:, :-1]) * fps).square().sum(-1)
    if mask is None:
        return err_t.mean(), (err_dt + cycle).mean()
    w = mask.to(err_t.dtype)
    n = w.sum().clamp_min(1.0)
    return (err_t * w).sum() / n, ((err_dt + cycle) * w).sum() / n


def stage_losses(y: torch.Tensor, batch: dict[str, torch.Tensor], fps: float) -> dict[str, torch.Tensor]:
    """The paper's FusionNet/RefineNet losses of one stage's output y (B, T, N_OUTPUT), unweighted.

    batch: y_true (B, T, N_OUTPUT) from encoding.targets, rot_camera_from_root (B, T, 3, 3) true,
    j_true_m (B, T, 24, 3) true root-frame joints, offsets_m (B, 1, 24, 3) of the subject's shape,
    contact (B, T, 2) float. Deviation: the foot-skating term weighs by the TRUE contact (the paper: the
    predicted q), so the network cannot lower L_fs by predicting no contact.
    """
    y_true = batch["y_true"]
    rot = y_rot_local(y)  # (B, T, 24, 3, 3)
    rot_true = y_rot_local(y_true)
    pos_m = forward_kinematics(rot, batch["offsets_m"])  # (B, T, 24, 3) root frame
    l_rot = _sq(rot[:, :, 1:] - rot_true[:, :, 1:], 3)
    l_fk = _sq(pos_m - batch["j_true_m"], 2)
    l_t, l_dt = _translation_losses(
        y[..., Y_SLICES["root_pos"]], y[..., Y_SLICES["root_vel"]], y_true, fps, None
    )
    logits = y[..., Y_SLICES["contact_logit"]]
    l_fc = (
        nn.functional.binary_cross_entropy_with_logits(logits, batch["contact"], reduction="none")
        .sum(-1)
        .mean()
    )
    # Foot skating: a foot on the ground stays put in the camera frame:
    # R_t f_t - R_{t-1} f_{t-1} + dT_t / fps = 0
    from edge.fusion.encoding import VEL_SCALE_MPS

    feet_cam = (batch["rot_camera_from_root"][:, :, None] @ pos_m[:, :, list(FOOT_JOINTS), :, None])[..., 0]
    step_m = y[:, 1:, None, Y_SLICES["root_vel"]] * (VEL_SCALE_MPS / fps)  # (B, T-1, 1, 3)
    slide = (feet_cam[:, 1:] - feet_cam[:, :-1] + step_m).square().sum(-1)  # (B, T-1, 2)
    l_fs = (batch["contact"][:, 1:] * slide).sum(-1).mean()
    jerk = pos_m[:, 3:] - 3 * pos_m[:, 2:-1] + 3 * pos_m[:, 1:-2] - pos_m[:, :-3]
    l_jk = _sq(jerk, 2)
    return {"phi": l_rot + LAMBDA_FK * l_fk, "t": l_t, "dt": l_dt, "fc": l_fc, "fs": l_fs, "jk": l_jk}


def sipose_loss(
    y: torch.Tensor, aux: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], fps: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """Total weighted loss over RefineNet (y), FusionNet (aux y_fusion), TransNet's T/dT and J_IMU, J_VIS.

    batch as `stage_losses`, plus trunk_seen (B, T) bool: TransNet is supervised only where it sees a trunk
    keypoint (in a camera dropout it cannot know T).
    """
    weights = {
        "phi": LAMBDA_PHI,
        "t": LAMBDA_T,
        "dt": LAMBDA_DT,
        "fc": LAMBDA_FC,
        "fs": LAMBDA_FS,
        "jk": LAMBDA_JK,
    }
    total = torch.zeros((), dtype=y.dtype, device=y.device)
    parts: dict[str, float] = {}
    for stage, out in (("refine", y), ("fusion", aux["y_fusion"])):
        for name, value in stage_losses(out, batch, fps).items():
            total = total + weights[name] * value
            parts[f"{stage}_{name}"] = float(value.detach())
    l_t, l_dt = _translation_losses(aux["t_init"], aux["dt_init"], batch["y_true"], fps, batch["trunk_seen"])
    j_true = batch["j_true_m"].flatten(-2)
    l_j_imu = _sq(aux["j_imu"] - j_true, 1)  # summed over the 72 values, as l_fk
    l_j_vis = _sq(aux["j_vis"] - j_true, 1)
    total = total + LAMBDA_T * l_t + LAMBDA_DT * l_dt + LAMBDA_J * (l_j_imu + l_j_vis)
    for name, value in (("trans_t", l_t), ("trans_dt", l_dt), ("j_imu", l_j_imu), ("j_vis", l_j_vis)):
        parts[name] = float(value.detach())
    parts["total"] = float(total.detach())
    return total, parts
