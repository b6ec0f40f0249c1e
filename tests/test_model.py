"""models/model.py: step == forward, the residual base, the loss, torch FK == edge.body.fk, checkpoints."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from test_encoding import _inputs, _sequence  # noqa: E402

from edge.body.fk import forward_kinematics as fk_numpy  # noqa: E402
from edge.body.rotations import random_rotation, rotation_angle_deg, sixd_to_matrix  # noqa: E402
from edge.body.shape import MEAN_BODY, BodyShape  # noqa: E402
from edge.fusion.encoding import N_INPUT, N_OUTPUT, X_SLICES, Y_SLICES, decode, encode, targets  # noqa: E402
from models.model import (  # noqa: E402
    LAMBDA_FC,
    ModelConfig,
    SiposeNet,
    forward_kinematics,
    offsets_from_bone_lengths,
    sipose_loss,
)
from models.model import sixd_to_matrix as sixd_to_matrix_torch  # noqa: E402

SMALL = ModelConfig(n_embd=32, n_hidden=16)
FPS = 60.0
N_FRAMES = 30


def _encoded_sequence(seed: int) -> tuple[dict[str, np.ndarray], torch.Tensor]:
    """A consistent synthetic sequence (test_encoding's) and its encoded inputs x (1, T, N_INPUT)."""
    s = _sequence(np.random.default_rng(seed), N_FRAMES)
    return s, torch.from_numpy(encode(_inputs(s)))[None]


def _loss_batch(s: dict[str, np.ndarray], x: torch.Tensor) -> dict[str, torch.Tensor]:
    """What sipose_loss reads, built from the truth of `s` as models/train.py builds it."""
    canonical = s["rot_local"].copy()
    canonical[:, 0] = np.eye(3)  # the loss's FK is in the root frame
    j_true_m, _ = fk_numpy(canonical, BodyShape(s["bone_lengths_m"]))
    y_true = targets(s["rot_local"], s["root_pos_m"], s["contact"], s["rot_cw"], s["t_cw"], FPS)
    bones = torch.from_numpy(s["bone_lengths_m"].astype(np.float32))
    rot_cam_root = (s["rot_cw"] @ s["rot_local"][:, 0]).astype(np.float32)
    return {
        "y_true": torch.from_numpy(y_true)[None],
        "rot_camera_from_root": torch.from_numpy(rot_cam_root)[None],
        "j_true_m": torch.from_numpy(j_true_m.astype(np.float32))[None],
        "offsets_m": offsets_from_bone_lengths(bones)[None, None],
        "contact": torch.from_numpy(s["contact"].astype(np.float32))[None],
        "root_seen": x[..., X_SLICES["root_meas"].stop - 1] > 0,
    }


def test_step_by_step_equals_forward_over_a_sequence() -> None:
    torch.manual_seed(0)
    model = SiposeNet(SMALL).eval()
    assert model.n_state == 2 * SMALL.n_hidden  # one LSTM: (h, c)
    x = torch.randn(3, 40, N_INPUT)
    with torch.no_grad():
        y, aux, state = model(x)
        assert y.shape == (3, 40, N_OUTPUT) and state.shape == (3, model.n_state)
        assert aux["base"].shape == (3, 40, N_OUTPUT)
        s = model.initial_state(3)
        assert s.shape == (3, model.n_state) and torch.all(s == 0)
        ys = []
        for t in range(40):
            yt, s = model.step(x[:, t], s)
            ys.append(yt)
        torch.testing.assert_close(torch.stack(ys, 1), y, atol=1e-5, rtol=0)
        torch.testing.assert_close(s, state, atol=1e-5, rtol=0)
        # a window split in two with the state carried over = the whole window
        y1, _, s1 = model(x[:, :25])
        y2, _, s2 = model(x[:, 25:], s1)
        torch.testing.assert_close(torch.cat([y1, y2], 1), y, atol=1e-5, rtol=0)
        torch.testing.assert_close(s2, state, atol=1e-5, rtol=0)
        # the state matters: the second half from a zero state is not the same
        y2_cold, _, _ = model(x[:, 25:])
        assert (y2_cold - y2).abs().max() > 1e-6


def test_use_shape_false_ignores_the_shape_block() -> None:
    x = torch.randn(1, 5, N_INPUT)
    x2 = x.clone()
    x2[..., X_SLICES["shape"]] += 1.0
    torch.manual_seed(1)
    model = SiposeNet(ModelConfig(n_embd=32, n_hidden=16, use_shape=False)).eval()
    torch.manual_seed(1)
    with_shape = SiposeNet(ModelConfig(n_embd=32, n_hidden=16, use_shape=True)).eval()
    with torch.no_grad():
        torch.testing.assert_close(model(x)[0], model(x2)[0], atol=0, rtol=0)
        # the same weights with use_shape do read it (the check above is not vacuous)
        assert (with_shape(x)[0] - with_shape(x2)[0]).abs().max() > 1e-6


def test_an_untrained_model_outputs_the_geometry() -> None:
    """y = base + head with the head near zero: the IK's pose and the camera's root come straight out."""
    s, x = _encoded_sequence(2)
    torch.manual_seed(2)
    model = SiposeNet(ModelConfig()).eval()  # the default size, as a training starts
    with torch.no_grad():
        y, aux, _ = model(x)
    ik = x[..., X_SLICES["ik"]]
    root_meas = x[..., X_SLICES["root_meas"]][..., :3]
    torch.testing.assert_close(y[..., Y_SLICES["rot6d"]], ik, atol=1e-2, rtol=0)
    torch.testing.assert_close(y[..., Y_SLICES["root_pos"]], root_meas, atol=1e-2, rtol=0)
    # the base is exactly those two blocks, nothing in the velocity and contact slots
    torch.testing.assert_close(aux["base"][..., Y_SLICES["rot6d"]], ik, atol=0, rtol=0)
    torch.testing.assert_close(aux["base"][..., Y_SLICES["root_pos"]], root_meas, atol=0, rtol=0)
    assert torch.all(aux["base"][..., Y_SLICES["root_vel"].start :] == 0)
    assert y[..., Y_SLICES["root_vel"].start :].abs().max() < 1e-2
    # decoded: the IK's rotations within a degree, the measured root within a few cm
    out = decode(y[0].numpy())
    ik_rot = sixd_to_matrix(ik[0].numpy().astype(np.float64).reshape(N_FRAMES, 23, 6))
    assert rotation_angle_deg(out.rot_local[:, 1:], ik_rot).max() < 1.0
    true_root_cam_m = s["root_pos_m"] @ s["rot_cw"].T + s["t_cw"]
    assert np.linalg.norm(out.root_pos_camera_m - true_root_cam_m, axis=-1).max() < 0.05
    np.testing.assert_allclose(out.contact_prob, 0.5, atol=0.01)


def test_sipose_loss_has_finite_gradients_and_its_parts_measure_the_right_things() -> None:
    s, x = _encoded_sequence(3)
    batch = _loss_batch(s, x)
    assert bool(batch["root_seen"].all())
    torch.manual_seed(3)
    model = SiposeNet(SMALL)
    y, aux, _ = model(x)
    loss, parts = sipose_loss(y, aux, batch, FPS)
    assert loss.ndim == 0 and math.isfinite(float(loss.detach()))
    assert set(parts) == {"phi", "t", "dt", "fc", "fs", "jk", "total"}
    loss.backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0

    # at the truth the pose, T and dT terms vanish
    y_true = batch["y_true"]
    _, at_truth = sipose_loss(y_true, {}, batch, FPS)
    assert at_truth["phi"] < 1e-8 and at_truth["t"] < 1e-8 and at_truth["dt"] < 1e-8
    # L_T counts only where the camera saw the root: an error on unseen frames costs nothing
    y_off = y_true.clone()
    y_off[:, :10, Y_SLICES["root_pos"]] += 0.1
    _, off_seen = sipose_loss(y_off, {}, batch, FPS)
    assert off_seen["t"] > 1e-3
    blind = dict(batch, root_seen=batch["root_seen"].clone())
    blind["root_seen"][:, :10] = False
    _, off_unseen = sipose_loss(y_off, {}, blind, FPS)
    assert off_unseen["t"] < 1e-8


def test_the_contact_term_falls_when_the_logits_agree_with_the_labels() -> None:
    s, x = _encoded_sequence(4)
    batch = _loss_batch(s, x)
    sign = 2.0 * batch["contact"] - 1.0  # +1 in contact, -1 not
    y = batch["y_true"].clone()
    parts = {}
    for name, scale in (("agree", 4.0), ("unsure", 0.0), ("disagree", -4.0)):
        y[..., Y_SLICES["contact_logit"]] = scale * sign
        _, parts[name] = sipose_loss(y, {}, batch, FPS)
    assert parts["agree"]["fc"] < parts["unsure"]["fc"] < parts["disagree"]["fc"]
    assert parts["unsure"]["fc"] == pytest.approx(2 * math.log(2.0), rel=1e-5)  # two feet, p = 0.5
    # only the contact term moved: foot skating weighs by the TRUE contact, not the predicted one
    d_total = parts["disagree"]["total"] - parts["agree"]["total"]
    d_fc = parts["disagree"]["fc"] - parts["agree"]["fc"]
    assert d_total == pytest.approx(LAMBDA_FC * d_fc, rel=1e-4)
    assert parts["agree"]["fs"] == parts["disagree"]["fs"]


def test_torch_fk_matches_edge_body_fk() -> None:
    rng = np.random.default_rng(0)
    rot = random_rotation(rng, 5 * 24).reshape(5, 24, 3, 3)
    shape = MEAN_BODY.scaled(rng.uniform(0.8, 1.2, 23))
    want, _ = fk_numpy(rot, shape)
    offsets = offsets_from_bone_lengths(torch.from_numpy(np.array(shape.bone_lengths_m)))
    np.testing.assert_allclose(offsets.numpy(), shape.offsets_m(), atol=1e-12)
    got = forward_kinematics(torch.from_numpy(rot), offsets)
    np.testing.assert_allclose(got.numpy(), want, atol=1e-10)
    sixd = rng.normal(size=(7, 6))
    np.testing.assert_allclose(
        sixd_to_matrix_torch(torch.from_numpy(sixd)).numpy(), sixd_to_matrix(sixd), atol=1e-12
    )


def test_checkpoint_rebuilds_the_model(tmp_path: Path) -> None:
    torch.manual_seed(2)
    model = SiposeNet(SMALL).eval()
    path = tmp_path / "m.pt"
    torch.save(model.checkpoint_dict(), path)
    again = SiposeNet.from_checkpoint(path)
    assert again.config == model.config and not again.training
    torch.testing.assert_close(again.base_idx, model.base_idx, atol=0, rtol=0)
    x = torch.randn(2, 6, N_INPUT)
    with torch.no_grad():
        torch.testing.assert_close(again(x)[0], model(x)[0], atol=0, rtol=0)
    with pytest.raises(AssertionError, match="unknown ModelConfig keys"):
        ModelConfig.from_dict({"n_embd": 8, "n_layers": 3})
    with pytest.raises(AssertionError, match="another encoding"):
        SiposeNet(ModelConfig(n_embd=8, n_hidden=4, n_input=N_INPUT + 1))


def test_default_size_fits_the_edge() -> None:
    config = ModelConfig()
    assert (config.n_embd, config.n_hidden, config.dropout) == (512, 128, 0.0)
    model = SiposeNet(config)
    assert 0.2e6 <= model.n_params() <= 1.5e6  # about 1.3 MB as int8 at most
    assert model.n_state == 2 * config.n_hidden == 256


def test_dropout_acts_in_training_only() -> None:
    """The MLP's dropout (against memorising 40 minutes of mocap) is off in eval mode, so the exported step,
    which runs in eval mode, is deterministic."""
    torch.manual_seed(0)
    model = SiposeNet(ModelConfig(n_embd=32, n_hidden=16, dropout=0.5))
    torch.nn.init.normal_(model.head.weight, std=0.1)  # so the features show in y
    x = torch.randn(1, 5, N_INPUT)
    model.train()
    assert not torch.equal(model(x)[0], model(x)[0])
    model.eval()
    with torch.no_grad():
        torch.testing.assert_close(model(x)[0], model(x)[0], atol=0, rtol=0)
    with pytest.raises(AssertionError):
        ModelConfig(dropout=1.0)


def test_the_pose_is_per_frame_and_the_root_and_contact_recurrent() -> None:
    """pose_per_frame (the default): the pose of a frame depends on that frame alone, so a different past
    leaves it unchanged, while T, dT and the contact still carry the LSTM's memory."""
    torch.manual_seed(1)
    model = SiposeNet(ModelConfig(n_embd=32, n_hidden=16, dropout=0.0)).eval()
    assert model.config.pose_per_frame and ModelConfig().pose_per_frame
    for head in (model.head, model.pose_head):
        torch.nn.init.normal_(head.weight, std=0.1)
    x = torch.randn(1, 6, N_INPUT)
    other_past = torch.cat([torch.randn(1, 5, N_INPUT), x[:, 5:]], dim=1)
    with torch.no_grad():
        y, y_other = model(x)[0][:, -1], model(other_past)[0][:, -1]
    pose = Y_SLICES["rot6d"]
    torch.testing.assert_close(y[..., pose], y_other[..., pose], atol=1e-6, rtol=0)
    assert (y[..., pose.stop :] - y_other[..., pose.stop :]).abs().max() > 1e-3
