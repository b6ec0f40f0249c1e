"""edge.fusion.inference on real onnxruntime sessions of a tiny model exported through models.export."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from edge.fusion import encoding
from edge.fusion.inference import FusionModel, FusionModelError, model_files

torch = pytest.importorskip("torch")

from fusionkit import export_tiny_model  # noqa: E402

NAME = "tiny_fusion"
# int8 vs torch per output value, tiny random model (outputs up to ~0.7); the shipped models' int8 tolerance
# is checked on real inputs in tests/test_export.py.
INT8_ATOL = 0.2


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("artifacts")
    export_tiny_model(folder, NAME)
    return folder


@pytest.fixture(scope="module")
def x_seq() -> np.ndarray:
    """(T, N_INPUT) in [-1, 1]: the range of the encoded inputs (6D rotations, PE values, confidences)."""
    return np.random.default_rng(7).uniform(-1.0, 1.0, (90, encoding.N_INPUT)).astype(np.float32)


def _torch_sequence(folder: Path, x: np.ndarray) -> np.ndarray:
    from models.model import SiposeNet

    model = SiposeNet.from_checkpoint(model_files(NAME, folder).checkpoint_pt)
    state = model.initial_state(1)
    ys = []
    with torch.no_grad():
        for frame in torch.from_numpy(x):
            y, state = model.step(frame[None], state)
            ys.append(y[0].numpy())
    return np.stack(ys)


def test_fp32_and_int8_steps_match_torch(artifacts: Path, x_seq: np.ndarray) -> None:
    y_torch = _torch_sequence(artifacts, x_seq)
    fp32 = FusionModel.load(NAME, precision="fp32", model_dir=artifacts)
    int8 = FusionModel.load(NAME, model_dir=artifacts)
    assert int8.precision == "int8" and int8.onnx_path.name == f"{NAME}.int8.onnx"
    y_fp32 = fp32.run_sequence(x_seq)
    y_int8 = int8.run_sequence(x_seq)
    assert y_fp32.shape == (x_seq.shape[0], encoding.N_OUTPUT) and y_fp32.dtype == np.float32
    np.testing.assert_allclose(y_fp32, y_torch, atol=1e-4)
    assert np.abs(y_int8 - y_torch).max() < INT8_ATOL
    assert np.abs(y_int8 - y_fp32).max() > 0  # it really is the quantised graph


def test_state_carries_between_steps_and_reset_clears_it(artifacts: Path, x_seq: np.ndarray) -> None:
    model = FusionModel.load(NAME, model_dir=artifacts)
    assert model.n_input == encoding.N_INPUT and model.n_output == encoding.N_OUTPUT
    first = model.run_sequence(x_seq[:30])
    assert np.any(model.state != 0)
    # stepping on without a reset continues the sequence: equals the tail of one long run
    model.reset()
    whole = model.run_sequence(x_seq[:60])
    model.reset()
    model.run_sequence(x_seq[:30])
    tail = model.run_sequence(x_seq[30:60], reset=False)
    np.testing.assert_array_equal(tail, whole[30:])
    np.testing.assert_array_equal(first, whole[:30])
    # the state matters: the same frame from a zero state gives another output
    model.reset()
    assert np.abs(model.step(x_seq[30]) - whole[30]).max() > 1e-6
    # one intra-op thread, as the edge computer runs it
    assert model.session.get_session_options().intra_op_num_threads == 1


def test_bound_buffers_give_the_plain_session_run(artifacts: Path, x_seq: np.ndarray) -> None:
    # step() runs on I/O-bound buffers, the state alternating between two: the same numbers as feeding the
    # session fresh arrays, through a state set from outside, and no returned y is overwritten later.
    model = FusionModel.load(NAME, model_dir=artifacts)
    state = np.zeros((1, model.n_state), np.float32)
    plain = []
    for frame in x_seq:
        y, state = model.session.run(None, {"x": frame[None], "state_in": state})
        plain.append(y[0])
    model.run_sequence(x_seq[:10])  # a state to forget
    model.reset()
    ys = [model.step(frame) for frame in x_seq[:45]]
    saved = model.state
    other = FusionModel.load(NAME, model_dir=artifacts)
    other.state = saved  # another session continues from this state
    ys += [other.step(frame) for frame in x_seq[45:]]
    np.testing.assert_array_equal(np.stack(ys), np.stack(plain))
    np.testing.assert_array_equal(other.state, state[0])


def test_load_by_path_and_by_name_from_the_model_dir(
    artifacts: Path, x_seq: np.ndarray, monkeypatch: pytest.MonkeyPatch
) -> None:
    by_path = FusionModel.load(artifacts / f"{NAME}.onnx")
    assert by_path.precision == "fp32"
    monkeypatch.setenv("SIPOSE_MODEL_DIR", str(artifacts))
    by_name = FusionModel.load(NAME, precision="fp32")
    np.testing.assert_array_equal(by_path.run_sequence(x_seq[:10]), by_name.run_sequence(x_seq[:10]))
    with pytest.raises(FusionModelError, match="precision"):
        FusionModel.load(artifacts / f"{NAME}.int8.onnx", precision="fp32")


def test_missing_and_mismatched_models_are_refused(artifacts: Path, tmp_path: Path) -> None:
    with pytest.raises(FusionModelError, match="does not exist.*models.export"):
        FusionModel.load("nope", model_dir=artifacts)
    for suffix in (".onnx", ".int8.onnx", ".json"):
        shutil.copy(artifacts / f"{NAME}{suffix}", tmp_path / f"{NAME}{suffix}")
    meta_path = tmp_path / f"{NAME}.json"
    meta = json.loads(meta_path.read_text())

    def load_with(top: dict | None = None, constants: dict | None = None) -> FusionModel:
        changed = json.loads(json.dumps(meta))
        changed.update(top or {})
        changed["encoding"].update(constants or {})
        meta_path.write_text(json.dumps(changed))
        return FusionModel.load(NAME, model_dir=tmp_path)

    with pytest.raises(FusionModelError, match=f"n_input = {encoding.N_INPUT - 1}, but"):
        load_with(top={"n_input": encoding.N_INPUT - 1})
    with pytest.raises(FusionModelError, match="acc_scale_mps2 = 9.81"):
        load_with(constants={"acc_scale_mps2": 9.81})
    with pytest.raises(FusionModelError, match="extra_constant = 1"):
        load_with(constants={"extra_constant": 1})
    with pytest.raises(FusionModelError, match="state_in"):
        load_with(top={"n_state": meta["n_state"] + 1})
    load_with()  # the untouched copy loads
    (tmp_path / f"{NAME}.int8.onnx").write_bytes(b"not onnx")
    with pytest.raises(FusionModelError, match="onnxruntime could not load"):
        FusionModel.load(NAME, model_dir=tmp_path)


def test_step_refuses_wrong_shapes(artifacts: Path) -> None:
    model = FusionModel.load(NAME, model_dir=artifacts)
    with pytest.raises(FusionModelError, match="x has shape"):
        model.step(np.zeros(encoding.N_INPUT + 1, np.float32))
    with pytest.raises(FusionModelError, match="x has shape"):
        model.run_sequence(np.zeros((4, 3), np.float32))
    with pytest.raises(FusionModelError, match="state has shape"):
        model.state = np.zeros(3)
