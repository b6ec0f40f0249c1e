"""Export a trained SiposeNet's per-frame `step` to ONNX (fp32 and dynamic int8), and check shipped artifacts.

    python -m models.export --ckpt OUT/ckpt.pt --out models/artifacts --name NAME [--data DIR]
    python -m models.export --out models/artifacts --name NAME --eval-report FILE.json   # merge a report in
    python -m models.export --check models/artifacts                                     # CI

Artifacts per model NAME (all in one folder, edge.paths.model_dir() at run time):

    NAME.onnx        fp32 ONNX of SiposeNet.step, opset 17, batch 1:
                     inputs  x (1, N_INPUT) float32, state_in (1, N_STATE) float32
                     outputs y (1, N_OUTPUT) float32, state_out (1, N_STATE) float32
    NAME.int8.onnx   onnxruntime.quantization.quantize_dynamic of NAME.onnx, QInt8 weights: the LSTM op
                     becomes DynamicQuantizeLSTM, Gemm/MatMul become MatMulInteger; the fed-back state stays
                     float (static QDQ quantised it and was slower and worse, see DESIGN.md "Networks and
                     inference")
    NAME.pt          the checkpoint reduced to weights + ModelConfig: what `--check` re-exports from
    NAME.json        metadata: format_version, name, encoding constants (edge.fusion.encoding), n_input,
                     n_output, n_state, io names/shapes, model_config, n_parameters, training_data
                     (models.train.dataset_hash of the data set + a summary), training (the checkpoint's
                     step, elapsed_s, val metrics, TrainConfig), code_version (git commit), torch/onnx/
                     onnxruntime versions, the int8 op types, sha256 and size of each artifact, evaluation
                     (merged by --eval-report; null until then)

`--check FOLDER` re-exports every NAME.pt with the current code into a temp dir and fails (exit 1) unless:
the shipped files' sha256 match NAME.json; the graph inputs/outputs (names, shapes, types) are equal; the
shipped and fresh fp32 ONNX agree within CHECK_FP32_ATOL on a fixed seeded sequence fed step by step; the
shipped int8 ONNX agrees with a fresh quantisation of the fresh fp32 within CHECK_INT8_ATOL (in practice
bit-identical: both are deterministic); NAME.json's encoding constants and sizes equal the current
edge/fusion/encoding.py's, and its model_config equals NAME.pt's.

torch and onnx are the `train` extra; the runtime (edge.fusion.inference) needs onnxruntime only.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from edge.errors import SiposeError
from edge.paths import REPO_ROOT

# -----------------------------------------------------------------------------
# defaults
FORMAT_VERSION = 1  # of NAME.json; bump when a key changes meaning
OPSET = 17
INPUT_NAMES = ("x", "state_in")
OUTPUT_NAMES = ("y", "state_out")
CHECK_FRAMES = 240  # length of the seeded sequence --check feeds step by step (4 s at 60 Hz)
CHECK_SEED = 0
CHECK_FP32_ATOL = 1e-6  # shipped vs freshly exported fp32 ONNX, max abs difference over the sequence
CHECK_INT8_ATOL = 1e-6  # shipped vs fresh quantisation of the fresh fp32 ONNX (bit-identical in practice)
INDEX_NAME = "index.json"  # models/dataset.py's index of a built data set
# -----------------------------------------------------------------------------


class ExportError(SiposeError):
    """A checkpoint, data set or artifact folder is unusable, or `--check` found a mismatch."""


# --- paths and small helpers --------------------------------------------------


def artifact_paths(folder: Path, name: str) -> dict[str, Path]:
    """The four files of model NAME in FOLDER, by role: fp32, int8, pt, json."""
    folder = Path(folder)
    return {
        "fp32": folder / f"{name}.onnx",
        "int8": folder / f"{name}.int8.onnx",
        "pt": folder / f"{name}.pt",
        "json": folder / f"{name}.json",
    }


def sha256_file(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _jsonable(value: Any) -> Any:
    """Encoding constants and configs as JSON values: slices -> [start, stop], arrays -> lists."""
    if isinstance(value, slice):
        return [value.start, value.stop]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    return value


def encoding_constants() -> dict[str, Any]:
    """edge.fusion.encoding's constants (scales, PE width, camera box, sizes, slices) as JSON values."""
    from edge.fusion import encoding

    return _jsonable(encoding.encoding_constants())


def code_version() -> str:
    """The git commit of the tree, `+dirty` when it has uncommitted changes, `unknown` outside git."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=REPO_ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return commit + ("+dirty" if dirty else "")


def training_data_hash(data_dir: Path) -> dict[str, Any]:
    """Identify a built data set: models.train.dataset_hash (the hash train.py stores in its checkpoint:
    sha256 over index.json's config hash and every file's input and config hash) plus a summary.

    Two builds from the same BVH files with the same settings give the same hash (models/dataset.py is
    deterministic); any changed input file, setting or format version changes it.
    """
    from models.train import dataset_hash

    path = Path(data_dir) / INDEX_NAME
    try:
        index = json.loads(path.read_text())
        files = index.get("files") or {}
        if not files:
            raise ExportError(f"{path} lists no files: build the data set first (`sipose dataset build`)")
        digest = dataset_hash(Path(data_dir))
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise ExportError(f"cannot read the data set index {path}: {e!r}") from e
    return {
        "sha256": digest,
        "config_hash": index.get("config_hash"),
        "files": len(files),
        "frames": int(sum(int(e.get("frames", 0)) for e in files.values())),
        "subjects": sorted({str(e.get("subject")) for e in files.values()}),
    }


# --- torch -> ONNX ---------------------------------------------------------------


def _import_torch():
    try:
        import torch
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ExportError("exporting needs torch and onnx: pip install -e '.[train]'") from e
    return torch


def load_model(pt_path: Path):
    """SiposeNet rebuilt from a training checkpoint or a NAME.pt, in eval mode on the CPU."""
    from models.model import SiposeNet

    try:
        model = SiposeNet.from_checkpoint(Path(pt_path))
    except (OSError, KeyError, RuntimeError) as e:
        raise ExportError(f"cannot rebuild SiposeNet from {pt_path}: {e}") from e
    return model.cpu().eval()


def write_weights_only(model, out_path: Path) -> None:
    """NAME.pt: weights + ModelConfig only (SiposeNet.checkpoint_dict), no optimizer or training state."""
    torch = _import_torch()
    torch.save(model.checkpoint_dict(), Path(out_path))


def export_fp32(model, path: Path, n_input: int) -> None:
    """torch -> ONNX of `model.step` (x (1, N_INPUT), state_in (1, N_STATE)) -> (y, state_out), checked."""
    torch = _import_torch()
    import onnx

    class _Step(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net

        def forward(self, x, state):  # x (1, N_INPUT), state (1, N_STATE)
            return self.net.step(x, state)

    x = torch.zeros(1, n_input)
    state = model.initial_state(1)
    with warnings.catch_warnings():
        # the TorchScript exporter is deprecated in torch >= 2.9 but is the one that emits the ONNX LSTM
        # op (which quantize_dynamic turns into DynamicQuantizeLSTM); its tracer warns about the fixed batch
        warnings.simplefilter("ignore")
        with torch.no_grad():
            torch.onnx.export(
                _Step(model).eval(),
                (x, state),
                str(path),
                input_names=list(INPUT_NAMES),
                output_names=list(OUTPUT_NAMES),
                opset_version=OPSET,
                dynamo=False,
            )
    onnx.checker.check_model(onnx.load(str(path)), full_check=True)


def quantize_int8(fp32_path: Path, int8_path: Path) -> None:
    """Dynamic int8 (QInt8 weights, per tensor) of an fp32 ONNX file."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # quantize_dynamic logs a pre-processing hint on every call
    try:
        quantize_dynamic(str(fp32_path), str(int8_path), weight_type=QuantType.QInt8)
    finally:
        root.setLevel(level)


# --- onnxruntime --------------------------------------------------------------


def ort_session(path: Path):
    """An onnxruntime CPU session with one intra-op thread (as the edge runtime runs it)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def io_signature(session) -> dict[str, list]:
    """Graph inputs and outputs as [name, shape, type] lists, for comparing two files."""
    return {
        "inputs": [[i.name, list(i.shape), i.type] for i in session.get_inputs()],
        "outputs": [[o.name, list(o.shape), o.type] for o in session.get_outputs()],
    }


def state_size(session) -> int:
    return int(session.get_inputs()[1].shape[1])


def run_onnx_sequence(session, x: np.ndarray) -> np.ndarray:
    """Feed x (T, N_INPUT) one frame at a time from a zero state -> y (T, N_OUTPUT) float32."""
    x = np.asarray(x, dtype=np.float32)
    state = np.zeros((1, state_size(session)), np.float32)  # (1, N_STATE)
    ys = []
    for frame in x:
        y, state = session.run(list(OUTPUT_NAMES), {"x": frame[None], "state_in": state})
        ys.append(y[0])
    return np.stack(ys)  # (T, N_OUTPUT)


def run_torch_sequence(model, x: np.ndarray) -> np.ndarray:
    """The same loop on torch `model.step` -> y (T, N_OUTPUT) float32."""
    torch = _import_torch()
    state = model.initial_state(1)  # (1, N_STATE)
    ys = []
    with torch.no_grad():
        for frame in torch.from_numpy(np.asarray(x, dtype=np.float32)):
            y, state = model.step(frame[None], state)
            ys.append(y[0].numpy())
    return np.stack(ys)  # (T, N_OUTPUT)


def seeded_inputs(n_frames: int, n_input: int, seed: int = CHECK_SEED) -> np.ndarray:
    """A fixed pseudo-random input sequence (T, N_INPUT) in [-1, 1], the range of 6D rotations and PE."""
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n_frames, n_input)).astype(np.float32)


def step_time_us(session, n_input: int, n_steps: int = 500) -> dict[str, float]:
    """Median and p99 of one `session.run` step in microseconds (a rough figure; see `sipose bench`)."""
    x = seeded_inputs(n_steps, n_input)
    state = np.zeros((1, state_size(session)), np.float32)
    times = []
    for frame in x:
        t0 = time.perf_counter()
        _, state = session.run(list(OUTPUT_NAMES), {"x": frame[None], "state_in": state})
        times.append((time.perf_counter() - t0) * 1e6)
    return {"p50": float(np.percentile(times, 50)), "p99": float(np.percentile(times, 99))}


def op_types(onnx_path: Path) -> dict[str, int]:
    """Node op types of an ONNX file with their counts (shows what quantize_dynamic converted)."""
    import onnx

    counts: dict[str, int] = {}
    for node in onnx.load(str(onnx_path)).graph.node:
        counts[node.op_type] = counts.get(node.op_type, 0) + 1
    return dict(sorted(counts.items()))


# --- export ---------------------------------------------------------------------


def build_onnx(pt_path: Path, folder: Path, name: str):
    """Rebuild model NAME from a checkpoint and write NAME.onnx and NAME.int8.onnx in FOLDER -> model."""
    from edge.fusion import encoding

    paths = artifact_paths(folder, name)
    model = load_model(pt_path)
    export_fp32(model, paths["fp32"], int(encoding.N_INPUT))
    quantize_int8(paths["fp32"], paths["int8"])
    return model


def model_metadata(model, name: str, paths: dict[str, Path], training_data: dict | None) -> dict[str, Any]:
    """NAME.json's content (without the evaluation table, which --eval-report merges in)."""
    import onnx
    import onnxruntime as ort

    from edge.fusion import encoding

    torch = _import_torch()
    session = ort_session(paths["fp32"])
    return {
        "format_version": FORMAT_VERSION,
        "name": name,
        "n_input": int(encoding.N_INPUT),
        "n_output": int(encoding.N_OUTPUT),
        "n_state": int(model.n_state),
        "io": io_signature(session),
        "encoding": encoding_constants(),
        "model_config": _jsonable(model.config),
        "n_parameters": int(sum(p.numel() for p in model.parameters())),
        "training_data": training_data,
        "code_version": code_version(),
        "versions": {"torch": torch.__version__, "onnx": onnx.__version__, "onnxruntime": ort.__version__},
        "opset": OPSET,
        "int8_op_types": op_types(paths["int8"]),
        "files": {
            role: {
                "file": paths[role].name,
                "sha256": sha256_file(paths[role]),
                "bytes": paths[role].stat().st_size,
            }
            for role in ("fp32", "int8", "pt")
        },
        "evaluation": None,
    }


def _read_checkpoint(ckpt_path: Path) -> dict:
    torch = _import_torch()
    try:
        ckpt = torch.load(Path(ckpt_path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError) as e:
        raise ExportError(f"cannot read checkpoint {ckpt_path}: {e}") from e
    if not isinstance(ckpt, dict):
        raise ExportError(f"{ckpt_path} is not a checkpoint dict")
    return ckpt


def _training_data_from(ckpt: dict, ckpt_path: Path, data_dir: Path | None) -> dict:
    """The training data identity: from --data (checked against the checkpoint's data_hash) or the
    checkpoint's own data_hash (train.py stores it) with the summary when its data folder is still here."""
    stored = ckpt.get("data_hash")
    if data_dir is None:
        if not isinstance(stored, str):
            raise ExportError(f"{ckpt_path} does not say which data set it was trained on: pass --data DIR")
        candidate = Path(str((ckpt.get("train_config") or {}).get("data", "")))
        if str(candidate) and (candidate / INDEX_NAME).is_file():
            found = training_data_hash(candidate)
            if found["sha256"] == stored:
                return found
        return {"sha256": stored}
    found = training_data_hash(data_dir)
    if isinstance(stored, str) and stored != found["sha256"]:
        raise ExportError(
            f"{ckpt_path} was trained on data set {stored[:12]}, "
            f"but --data {data_dir} is {found['sha256'][:12]}"
        )
    return found


def _training_state(ckpt: dict, ckpt_path: Path) -> dict[str, Any]:
    """What train.py recorded about the run (step, time, validation metrics, its TrainConfig, where it
    started from), plus its validation curve (OUT/curve.jsonl beside the checkpoint, when there)."""
    keys = ("step", "elapsed_s", "val", "train_config", "init_from")
    state = {k: _jsonable(ckpt[k]) for k in keys if k in ckpt}
    curve_path = Path(ckpt_path).with_name("curve.jsonl")
    if curve_path.is_file():
        state["curve"] = [json.loads(line) for line in curve_path.read_text().splitlines() if line.strip()]
    return state


def export_model(ckpt_path: Path, out_dir: Path, name: str, data_dir: Path | None = None) -> dict[str, Any]:
    """Write NAME.pt, NAME.onnx, NAME.int8.onnx and NAME.json into OUT_DIR -> the metadata written.

    An existing NAME.json's evaluation table is kept only when the artifacts are byte-identical to the
    ones it was measured on.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = artifact_paths(out_dir, name)
    ckpt = _read_checkpoint(ckpt_path)
    training_data = _training_data_from(ckpt, ckpt_path, data_dir)
    previous = _read_json(paths["json"]) if paths["json"].exists() else None
    write_weights_only(load_model(ckpt_path), paths["pt"])
    model = build_onnx(paths["pt"], out_dir, name)
    meta = model_metadata(model, name, paths, training_data)
    meta["training"] = _training_state(ckpt, ckpt_path)
    if previous and previous.get("files") == meta["files"]:
        meta["evaluation"] = previous.get("evaluation")
    _write_json(paths["json"], meta)
    return meta


def merge_eval_report(folder: Path, name: str, report_path: Path) -> dict[str, Any]:
    """Put an evaluation report (a JSON object, e.g. `sipose eval --report`) into NAME.json's evaluation."""
    paths = artifact_paths(folder, name)
    meta = _read_json(paths["json"])
    report = _read_json(Path(report_path))
    meta["evaluation"] = report
    _write_json(paths["json"], meta)
    return meta


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ExportError(f"cannot read {path}: {e}") from e
    if not isinstance(data, dict):
        raise ExportError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def _write_json(path: Path, data: dict) -> None:
    tmp = Path(path).with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)


# --- check ----------------------------------------------------------------------


def check_model(folder: Path, name: str) -> list[str]:
    """Problems with the shipped artifacts of NAME in FOLDER (empty: all match the current code)."""
    from edge.fusion import encoding

    paths = artifact_paths(folder, name)
    missing = [p.name for p in paths.values() if not p.exists()]
    if missing:
        return [f"{name}: missing {', '.join(missing)}"]
    problems: list[str] = []
    meta = _read_json(paths["json"])
    for role in ("fp32", "int8", "pt"):
        recorded = (meta.get("files") or {}).get(role, {}).get("sha256")
        actual = sha256_file(paths[role])
        if recorded != actual:
            problems.append(
                f"{name}: {paths[role].name} sha256 {actual[:12]} != {name}.json's {str(recorded)[:12]}"
            )
    current = encoding_constants()
    shipped = meta.get("encoding") or {}
    for key in sorted(set(current) | set(shipped)):
        if current.get(key) != shipped.get(key):
            problems.append(
                f"{name}: encoding constant {key} is {current.get(key)!r} in edge/fusion/encoding.py "
                f"but {shipped.get(key)!r} in {name}.json"
            )
    for key, value in (("n_input", encoding.N_INPUT), ("n_output", encoding.N_OUTPUT)):
        if meta.get(key) != int(value):
            problems.append(f"{name}: {name}.json {key} {meta.get(key)} != encoding.py's {int(value)}")

    with tempfile.TemporaryDirectory(prefix="sipose-check-") as tmp:
        try:
            model = build_onnx(paths["pt"], Path(tmp), name)
        except (ExportError, RuntimeError, ValueError) as e:
            return problems + [f"{name}: re-export of {paths['pt'].name} failed: {e}"]
        fresh = artifact_paths(Path(tmp), name)
        if meta.get("model_config") != _jsonable(model.config):
            problems.append(f"{name}: {name}.json model_config differs from {paths['pt'].name}'s")
        if meta.get("n_state") != int(model.n_state):
            problems.append(
                f"{name}: {name}.json n_state {meta.get('n_state')} != the model's {model.n_state}"
            )
        x = seeded_inputs(CHECK_FRAMES, int(encoding.N_INPUT))
        for role, atol in (("fp32", CHECK_FP32_ATOL), ("int8", CHECK_INT8_ATOL)):
            try:
                shipped_session = ort_session(paths[role])
            except Exception as e:  # onnxruntime raises its own unrelated exception types
                problems.append(f"{name}: onnxruntime cannot load {paths[role].name}: {e}")
                continue
            fresh_session = ort_session(fresh[role])
            if io_signature(shipped_session) != io_signature(fresh_session):
                problems.append(
                    f"{name}: {paths[role].name} inputs/outputs {io_signature(shipped_session)} "
                    f"!= re-exported {io_signature(fresh_session)}"
                )
                continue
            diff = float(
                np.max(np.abs(run_onnx_sequence(shipped_session, x) - run_onnx_sequence(fresh_session, x)))
            )
            if not diff <= atol:
                problems.append(
                    f"{name}: {paths[role].name} differs from a re-export with the current code: "
                    f"max |dy| {diff:.3g} over {CHECK_FRAMES} frames > {atol:g}"
                )
    return problems


def check_folder(folder: Path) -> list[str]:
    """Problems with every model NAME.pt in FOLDER; a folder with no NAME.pt is a problem too."""
    folder = Path(folder)
    names = sorted(p.stem for p in folder.glob("*.pt"))
    if not names:
        return [f"{folder}: no NAME.pt artifacts to check"]
    problems: list[str] = []
    for name in names:
        problems += check_model(folder, name)
    return problems


# --- command line ------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m models.export", description=__doc__.split("\n\n")[0])
    parser.add_argument("--ckpt", type=Path, help="training checkpoint (OUT/ckpt.pt) to export")
    parser.add_argument(
        "--out", type=Path, default=REPO_ROOT / "models" / "artifacts", help="artifact folder"
    )
    parser.add_argument("--name", help="model name: NAME.onnx, NAME.int8.onnx, NAME.json, NAME.pt")
    parser.add_argument(
        "--data", type=Path, help="the data set it was trained on (for the training data hash)"
    )
    parser.add_argument("--eval-report", type=Path, help="merge this evaluation report into NAME.json")
    parser.add_argument(
        "--check", type=Path, metavar="FOLDER", help="verify every NAME.pt's shipped ONNX files"
    )
    args = parser.parse_args(argv)
    try:
        if args.check is not None:
            problems = check_folder(args.check)
            for line in problems:
                print(f"export check: {line}", file=sys.stderr)
            if problems:
                return 1
            print(f"export check: {args.check}: all artifacts match the current code")
            return 0
        if not args.name:
            parser.error("--name is required (or --check FOLDER)")
        if args.ckpt is None and args.eval_report is None:
            parser.error("give --ckpt to export, --eval-report to merge a report, or --check FOLDER")
        if args.ckpt is not None:
            meta = export_model(args.ckpt, args.out, args.name, args.data)
            sizes = ", ".join(f"{f['file']} {f['bytes'] / 1e6:.2f} MB" for f in meta["files"].values())
            print(f"exported {args.name}: {sizes}")
        if args.eval_report is not None:
            merge_eval_report(args.out, args.name, args.eval_report)
            print(f"merged {args.eval_report} into {artifact_paths(args.out, args.name)['json']}")
    except ExportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
