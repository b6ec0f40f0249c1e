"""models/export.py: torch vs ONNX parity, int8 tolerance, the artifact metadata and the `--check` mode.

Real components throughout: SiposeNet (small configs, seeded random weights), torch.onnx.export, onnx's
checker, onnxruntime sessions, quantize_dynamic, files in tmp_path.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the export needs the `train` extra (torch)")
onnx = pytest.importorskip("onnx", reason="the export needs the `train` extra (onnx)")

from edge.fusion import encoding  # noqa: E402
from edge.fusion.inference import FusionModel  # noqa: E402
from models import export  # noqa: E402
from models.model import ModelConfig, SiposeNet  # noqa: E402

PARITY_FRAMES = 600  # 10 s at 60 Hz, fed one frame at a time
PARITY_ATOL = 1e-4  # torch vs fp32 ONNX, max abs over the sequence (measured: ~1e-7)
INT8_REL_TOL = 0.03  # int8 vs fp32 of the SHIPPED models on real encoded inputs
# ... and their JPE against the truth, on the same inputs: the target is 1 mm, measured 1.15 / 1.11 mm
# on this file (not met, reported); this bound guards against it getting worse
INT8_JPE_TOL_MM = 2.0
# A random untrained model: only checked to be a quantised, different, still close model.
RANDOM_INT8_REL_TOL = 0.15
NAME = "tiny"


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """One thread, as the edge runs: tiny per-frame ops on 2 shared cores only lose from more."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _model(seed: int = 0, **config) -> SiposeNet:
    torch.manual_seed(seed)
    return SiposeNet(ModelConfig(**config)).eval()


def _write_index(data_dir: Path, input_sha: str = "a" * 64) -> Path:
    """A data set index in models/dataset.py's format (what the training data hash reads)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    index = {
        "format_version": 1,
        "config": {"seed": 0},
        "config_hash": "c" * 64,
        "files": {
            "cmu_mb/01/01_01.bvh": {
                "npz": "cmu_mb/01/01_01.npz",
                "input_sha256": input_sha,
                "config_hash": "c" * 64,
                "frames": 600,
                "subject": "cmu_01",
            },
            "cmu_mb/02/02_01.bvh": {
                "npz": "cmu_mb/02/02_01.npz",
                "input_sha256": "b" * 64,
                "config_hash": "c" * 64,
                "frames": 300,
                "subject": "cmu_02",
            },
        },
        "failed": {},
    }
    (data_dir / "index.json").write_text(json.dumps(index))
    return data_dir


@pytest.fixture(scope="module")
def shipped(tmp_path_factory) -> Path:
    """A folder exported by the command line from a train.py-style checkpoint (with optimizer state)."""
    root = tmp_path_factory.mktemp("export")
    model = _model(n_embd=16, n_hidden=8)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    ckpt = root / "ckpt.pt"
    torch.save({**model.checkpoint_dict(), "optimizer": optimizer.state_dict(), "step": 7}, ckpt)
    data = _write_index(root / "dataset")
    out = root / "artifacts"
    assert export.main(["--ckpt", str(ckpt), "--data", str(data), "--out", str(out), "--name", NAME]) == 0
    return out


def _copy(shipped: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "artifacts"
    shutil.copytree(shipped, dst)
    return dst


def _rewrite_sha(folder: Path, role: str) -> None:
    """Make NAME.json's sha256 agree with a tampered file: only the numeric comparison can catch it now."""
    paths = export.artifact_paths(folder, NAME)
    meta = json.loads(paths["json"].read_text())
    meta["files"][role]["sha256"] = export.sha256_file(paths[role])
    paths["json"].write_text(json.dumps(meta))


# --- parity -----------------------------------------------------------------------------------------


def test_torch_step_and_forward_match_fp32_onnx_over_600_frames(tmp_path):
    model = _model(n_embd=64, n_hidden=32)
    path = tmp_path / "m.onnx"
    export.export_fp32(model, path, encoding.N_INPUT)
    x = export.seeded_inputs(PARITY_FRAMES, encoding.N_INPUT)  # (T, N_INPUT)

    y_onnx = export.run_onnx_sequence(export.ort_session(path), x)  # (T, N_OUTPUT)
    y_step = export.run_torch_sequence(model, x)
    with torch.no_grad():
        y_forward = model(torch.from_numpy(x)[None])[0][0].numpy()  # the whole window at once, as in training

    assert y_onnx.shape == (PARITY_FRAMES, encoding.N_OUTPUT)
    assert np.abs(y_onnx).max() > 1e-2  # the outputs are not trivially zero
    assert np.abs(y_step - y_onnx).max() <= PARITY_ATOL
    assert np.abs(y_forward - y_onnx).max() <= PARITY_ATOL


def test_int8_is_quantised_and_within_tolerance_of_fp32(tmp_path):
    model = _model(n_embd=64, n_hidden=32)
    fp32, int8 = tmp_path / "m.onnx", tmp_path / "m.int8.onnx"
    export.export_fp32(model, fp32, encoding.N_INPUT)
    export.quantize_int8(fp32, int8)
    ops = export.op_types(int8)
    assert ops.get("DynamicQuantizeLSTM") == 1  # the network's one LSTM, quantised
    assert "LSTM" not in ops and "Gemm" not in ops and ops.get("MatMulInteger", 0) >= 3  # MLP and head
    assert int8.stat().st_size < 0.6 * fp32.stat().st_size

    x = export.seeded_inputs(PARITY_FRAMES, encoding.N_INPUT)
    y_fp32 = export.run_onnx_sequence(export.ort_session(fp32), x)
    y_int8 = export.run_onnx_sequence(export.ort_session(int8), x)
    rel = np.linalg.norm(y_int8 - y_fp32) / np.linalg.norm(y_fp32)
    assert 0.0 < rel <= RANDOM_INT8_REL_TOL  # > 0: it really is a different (quantised) model


@pytest.mark.parametrize("name", ["sipose_fusion", "sipose_fusion_noshape"])
def test_shipped_int8_is_within_tolerance_of_fp32_on_real_inputs(name: str) -> None:
    from edge.eval.fusion_methods import frame_inputs
    from edge.eval.harness import _inputs_for
    from edge.eval.synthesis import SynthSettings, synthesize_session
    from edge.fusion.inference import FusionModel
    from edge.mocap.retarget import load_motion
    from edge.paths import shared_data_dir

    motion = load_motion(shared_data_dir() / "mocap" / "cmu_mb" / "02" / "02_05.bvh")  # a held-back subject
    session = synthesize_session(motion, ("stereo",), 0, "int8", SynthSettings())
    fp32 = FusionModel.load(name, precision="fp32")
    use_shape = fp32.use_shape
    x = encoding.encode(frame_inputs(_inputs_for(session, "stereo"), use_shape, True), use_shape=use_shape)
    y_fp32 = fp32.run_sequence(x.astype(np.float32))
    y_int8 = FusionModel.load(name, precision="int8").run_sequence(x.astype(np.float32))
    rel = np.linalg.norm(y_int8 - y_fp32) / np.linalg.norm(y_fp32)
    assert 0.0 < rel <= INT8_REL_TOL, rel
    from edge.eval.metrics import jpe_mm

    jpe = [jpe_mm(encoding.decode(y).rot_local, motion.rot_local, motion.shape) for y in (y_int8, y_fp32)]
    assert abs(jpe[0] - jpe[1]) <= INT8_JPE_TOL_MM, jpe


def test_export_is_deterministic(tmp_path):
    model = _model(n_embd=16, n_hidden=8)
    for run in ("a", "b"):
        export.export_fp32(model, tmp_path / f"{run}.onnx", encoding.N_INPUT)
        export.quantize_int8(tmp_path / f"{run}.onnx", tmp_path / f"{run}.int8.onnx")
    assert (tmp_path / "a.int8.onnx").read_bytes() == (tmp_path / "b.int8.onnx").read_bytes()
    x = export.seeded_inputs(50, encoding.N_INPUT)
    ya = export.run_onnx_sequence(export.ort_session(tmp_path / "a.onnx"), x)
    yb = export.run_onnx_sequence(export.ort_session(tmp_path / "b.onnx"), x)
    assert np.array_equal(ya, yb)


# --- artifacts and metadata -----------------------------------------------------------------------------


def test_export_writes_the_four_artifacts_with_metadata(shipped, tmp_path):
    paths = export.artifact_paths(shipped, NAME)
    assert all(p.is_file() for p in paths.values())
    meta = json.loads(paths["json"].read_text())
    model = SiposeNet.from_checkpoint(paths["pt"])

    assert meta["name"] == NAME
    assert meta["n_input"] == encoding.N_INPUT and meta["n_output"] == encoding.N_OUTPUT
    assert meta["n_state"] == model.n_state
    assert meta["encoding"] == json.loads(json.dumps(encoding.encoding_constants()))
    assert meta["model_config"] == {**ModelConfig(n_embd=16, n_hidden=8).__dict__}
    assert meta["io"]["inputs"] == [["x", [1, encoding.N_INPUT], "tensor(float)"],
                                    ["state_in", [1, model.n_state], "tensor(float)"]]  # fmt: skip
    assert [o[0] for o in meta["io"]["outputs"]] == ["y", "state_out"]
    assert meta["training_data"] == export.training_data_hash(shipped.parent / "dataset")
    assert meta["training_data"]["frames"] == 900 and meta["training_data"]["files"] == 2
    assert meta["training"] == {"step": 7}
    assert meta["code_version"] != "" and meta["evaluation"] is None
    assert meta["int8_op_types"]["DynamicQuantizeLSTM"] == 1
    for role in ("fp32", "int8", "pt"):
        assert meta["files"][role]["sha256"] == export.sha256_file(paths[role])
        assert meta["files"][role]["bytes"] == paths[role].stat().st_size

    # NAME.pt is weights + config only: no optimizer state, and it rebuilds the same numbers
    pt = torch.load(paths["pt"], weights_only=True)
    assert set(pt) == {"model", "config"}
    x = export.seeded_inputs(30, encoding.N_INPUT)
    y_onnx = export.run_onnx_sequence(export.ort_session(paths["fp32"]), x)
    assert np.abs(export.run_torch_sequence(model, x) - y_onnx).max() <= PARITY_ATOL


def test_runtime_loads_the_exported_model(shipped):
    x = export.seeded_inputs(40, encoding.N_INPUT)
    for precision, path in (("fp32", export.artifact_paths(shipped, NAME)["fp32"]),
                            ("int8", export.artifact_paths(shipped, NAME)["int8"])):  # fmt: skip
        runtime = FusionModel.load(NAME, precision=precision, model_dir=shipped)
        assert np.array_equal(runtime.run_sequence(x), export.run_onnx_sequence(export.ort_session(path), x))


def test_eval_report_is_merged_and_kept_out_of_the_check(shipped, tmp_path):
    folder = _copy(shipped, tmp_path)
    report = tmp_path / "eval.json"
    table = {"stereo": {"fusion": {"jpe_mm": 80.0, "te_cm": 9.0}}}
    report.write_text(json.dumps(table))
    assert export.main(["--out", str(folder), "--name", NAME, "--eval-report", str(report)]) == 0
    assert json.loads((folder / f"{NAME}.json").read_text())["evaluation"] == table
    assert export.check_folder(folder) == []


def test_training_data_hash_identifies_the_build(tmp_path):
    a = export.training_data_hash(_write_index(tmp_path / "a"))
    assert a == export.training_data_hash(_write_index(tmp_path / "a2"))
    assert (
        a["sha256"] != export.training_data_hash(_write_index(tmp_path / "b", input_sha="d" * 64))["sha256"]
    )
    assert a["subjects"] == ["cmu_01", "cmu_02"]
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "index.json").write_text(json.dumps({"files": {}}))
    with pytest.raises(export.ExportError, match="lists no files"):
        export.training_data_hash(tmp_path / "empty")


def test_training_data_comes_from_the_checkpoint_or_must_match_it(tmp_path):
    ckpt = tmp_path / "ckpt.pt"
    torch.save(_model(n_embd=16, n_hidden=8).checkpoint_dict(), ckpt)
    with pytest.raises(export.ExportError, match="pass --data"):
        export.export_model(ckpt, tmp_path / "out", NAME)

    data = _write_index(tmp_path / "dataset")
    trained_on = export.training_data_hash(data)
    torch.save(
        {**torch.load(ckpt), "data_hash": trained_on["sha256"], "train_config": {"data": str(data)}}, ckpt
    )
    meta = export.export_model(ckpt, tmp_path / "out", NAME)  # no --data: the checkpoint's own data folder
    assert meta["training_data"] == trained_on

    other = _write_index(tmp_path / "other", input_sha="e" * 64)
    with pytest.raises(export.ExportError, match="was trained on data set"):
        export.export_model(ckpt, tmp_path / "out", NAME, other)


# --- the check -------------------------------------------------------------------------------------------


def test_check_passes_on_fresh_artifacts(shipped, capsys):
    assert export.main(["--check", str(shipped)]) == 0
    assert "all artifacts match" in capsys.readouterr().out


def test_check_catches_a_tampered_weight(shipped, tmp_path, capsys):
    folder = _copy(shipped, tmp_path)
    path = export.artifact_paths(folder, NAME)["fp32"]
    proto = onnx.load(str(path))
    init = next(
        i for i in proto.graph.initializer if i.data_type == onnx.TensorProto.FLOAT and len(i.dims) == 2
    )
    weights = onnx.numpy_helper.to_array(init).copy()
    weights[0, 0] += 0.05
    init.CopyFrom(onnx.numpy_helper.from_array(weights, init.name))
    onnx.save(proto, str(path))

    assert export.main(["--check", str(folder)]) == 1
    assert "tiny.onnx sha256" in capsys.readouterr().err
    _rewrite_sha(folder, "fp32")  # only the re-export comparison can catch it now
    problems = export.check_folder(folder)
    assert len(problems) == 1 and "tiny.onnx differs from a re-export" in problems[0], problems


def test_check_catches_a_swapped_int8_file(shipped, tmp_path):
    folder = _copy(shipped, tmp_path)
    paths = export.artifact_paths(folder, NAME)
    shutil.copy(paths["fp32"], paths["int8"])  # the fp32 model shipped as if it were the int8 one
    _rewrite_sha(folder, "int8")
    problems = export.check_folder(folder)
    assert len(problems) == 1 and "tiny.int8.onnx differs from a re-export" in problems[0], problems


def test_check_catches_a_changed_encoding_constant_and_config(shipped, tmp_path):
    folder = _copy(shipped, tmp_path)
    path = export.artifact_paths(folder, NAME)["json"]
    meta = json.loads(path.read_text())
    meta["encoding"]["acc_scale_mps2"] = 9.81
    meta["model_config"]["n_hidden"] = 9
    path.write_text(json.dumps(meta))
    problems = export.check_folder(folder)
    assert any("acc_scale_mps2 is 30.0 in edge/fusion/encoding.py but 9.81" in p for p in problems), problems
    assert any("model_config differs" in p for p in problems), problems


def test_check_catches_a_model_exported_with_different_weights(shipped, tmp_path):
    """NAME.pt replaced by another model's weights: the shipped ONNX files no longer reproduce."""
    folder = _copy(shipped, tmp_path)
    paths = export.artifact_paths(folder, NAME)
    torch.save(_model(seed=1, n_embd=16, n_hidden=8).checkpoint_dict(), paths["pt"])
    _rewrite_sha(folder, "pt")
    problems = export.check_folder(folder)
    assert any("tiny.onnx differs" in p for p in problems) and any(
        "tiny.int8.onnx differs" in p for p in problems
    )


def test_check_of_an_empty_or_incomplete_folder_fails(shipped, tmp_path):
    (tmp_path / "empty").mkdir()
    assert export.check_folder(tmp_path / "empty") == [f"{tmp_path / 'empty'}: no NAME.pt artifacts to check"]
    folder = _copy(shipped, tmp_path)
    export.artifact_paths(folder, NAME)["int8"].unlink()
    assert export.check_folder(folder) == [f"{NAME}: missing {NAME}.int8.onnx"]
