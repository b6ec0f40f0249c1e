"""models/model.py: step == forward, the torch FK == edge.body.fk, checkpoints rebuild the model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from edge.body.fk import forward_kinematics as fk_numpy  # noqa: E402
from edge.body.rotations import random_rotation, sixd_to_matrix  # noqa: E402
from edge.body.shape import MEAN_BODY  # noqa: E402
from edge.fusion.encoding import N_INPUT, N_OUTPUT, X_SLICES  # noqa: E402
from models.model import (  # noqa: E402
    ModelConfig,
    SiposeNet,
    forward_kinematics,
    offsets_from_bone_lengths,
)
from models.model import sixd_to_matrix as sixd_to_matrix_torch  # noqa: E402

SMALL = ModelConfig(n_embd=32, n_hidden=16)


def test_step_by_step_equals_forward_over_a_sequence() -> None:
    torch.manual_seed(0)
    model = SiposeNet(SMALL).eval()
    assert model.n_state == 10 * SMALL.n_hidden
    x = torch.randn(3, 40, N_INPUT)
    with torch.no_grad():
        y, aux, state = model(x)
        assert y.shape == (3, 40, N_OUTPUT) and state.shape == (3, model.n_state)
        assert aux["j_imu"].shape == (3, 40, 72) and aux["t_init"].shape == (3, 40, 3)
        s = model.initial_state(3)
        assert torch.all(s == 0)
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


def test_use_shape_false_ignores_the_shape_block() -> None:
    torch.manual_seed(1)
    model = SiposeNet(ModelConfig(n_embd=32, n_hidden=16, use_shape=False)).eval()
    x = torch.randn(1, 5, N_INPUT)
    x2 = x.clone()
    x2[..., X_SLICES["shape"]] += 1.0
    with torch.no_grad():
        torch.testing.assert_close(model(x)[0], model(x2)[0])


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
    assert again.config == model.config
    x = torch.randn(2, 6, N_INPUT)
    with torch.no_grad():
        torch.testing.assert_close(again(x)[0], model(x)[0], atol=0, rtol=0)
    with pytest.raises(AssertionError, match="unknown ModelConfig keys"):
        ModelConfig.from_dict({"n_embd": 8, "n_layers": 3})


def test_default_size_fits_the_edge() -> None:
    model = SiposeNet(ModelConfig())
    assert 0.5e6 <= model.n_params() <= 1.5e6  # about 1.3 MB as int8
