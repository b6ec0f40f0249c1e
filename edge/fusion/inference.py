"""The per-frame fusion step on onnxruntime: one `step` per camera tick, recurrent state kept here.

The shipped model (models/export.py) is the whole per-frame function of the fusion network exported as
one ONNX graph: inputs `x` (1, N_INPUT) and `state_in` (1, N_STATE), outputs `y` (1, N_OUTPUT) and
`state_out` (1, N_STATE). This module owns the state between calls; the input encoding and the output
decoding are edge.fusion.encoding's (defined once, shared with training), so a caller does

    model = FusionModel.load("sipose_fusion")           # int8 from edge.paths.model_dir()
    model.reset()
    y = model.step(encode(frame_inputs))                # (N_OUTPUT,) per frame
    out = decode(y)

Artifacts of a model NAME (edge.paths.model_dir()): `NAME.int8.onnx` (dynamic int8, what the runtime
runs), `NAME.onnx` (fp32), `NAME.json` (metadata: the encoding constants, N_INPUT / N_OUTPUT / N_STATE,
the model config, the training data hash, the code version, the evaluation table). `load` refuses a
model whose metadata or graph disagree with this checkout's encoding, by name and value.

onnxruntime runs with one intra-op and one inter-op thread (the edge computer runs the camera, the pods
and the tracker beside it) and only APIs that onnxruntime 1.23 has (the last cp310 wheel, DESIGN.md).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from edge.fusion import FusionError

Precision = Literal["int8", "fp32"]
PRECISIONS: tuple[str, ...] = ("int8", "fp32")
INPUT_NAMES: tuple[str, str] = ("x", "state_in")
OUTPUT_NAMES: tuple[str, str] = ("y", "state_out")


class FusionModelError(FusionError):
    """A model's files are missing, unreadable, or disagree with this checkout's input encoding."""


@dataclass(frozen=True)
class ModelFiles:
    """The artifact paths of one model NAME (they need not all exist)."""

    name: str
    fp32_onnx: Path
    int8_onnx: Path
    meta_json: Path
    checkpoint_pt: Path

    def onnx(self, precision: str) -> Path:
        """The ONNX file of `precision` ("int8" or "fp32")."""
        if precision not in PRECISIONS:
            raise FusionModelError(f"precision {precision!r} unknown; expected one of {PRECISIONS}")
        return self.int8_onnx if precision == "int8" else self.fp32_onnx


def model_files(name: str, directory: str | Path | None = None) -> ModelFiles:
    """The artifact paths of model `name` in `directory` (default edge.paths.model_dir())."""
    if directory is None:
        from edge.paths import model_dir

        directory = model_dir()
    d = Path(directory)
    return ModelFiles(
        name=name,
        fp32_onnx=d / f"{name}.onnx",
        int8_onnx=d / f"{name}.int8.onnx",
        meta_json=d / f"{name}.json",
        checkpoint_pt=d / f"{name}.pt",
    )


def _files_for(path_or_name: str | Path, model_dir: str | Path | None) -> tuple[ModelFiles, str | None]:
    """(files, precision implied by an explicit .onnx path or None) for a NAME or a path."""
    path = Path(path_or_name)
    text = str(path_or_name)
    if text.endswith(".onnx") or text.endswith(".json") or path.is_file():
        stem = path.name
        precision: str | None = None
        for suffix, prec in ((".int8.onnx", "int8"), (".onnx", "fp32"), (".json", None)):
            if stem.endswith(suffix):
                stem, precision = stem[: -len(suffix)], prec
                break
        return model_files(stem, path.parent), precision
    if path.parent != Path("."):
        raise FusionModelError(
            f"{path_or_name!r} is neither a model NAME nor an existing NAME.onnx / NAME.int8.onnx / NAME.json"
        )
    return model_files(text, model_dir), None


def read_metadata(path: str | Path) -> dict[str, Any]:
    """A model's NAME.json as a dict."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except FileNotFoundError:
        raise FusionModelError(
            f"model metadata {path} does not exist (every NAME.onnx has a NAME.json beside it)"
        ) from None
    except (OSError, ValueError) as exc:
        raise FusionModelError(f"model metadata {path} is unreadable: {exc}") from None
    if not isinstance(meta, dict):
        raise FusionModelError(f"model metadata {path} holds a {type(meta).__name__}, expected a JSON object")
    return meta


def _meta_int(meta: dict[str, Any], key: str, path: Path) -> int:
    value = meta.get(key, meta.get(key.upper()))
    if isinstance(value, bool) or not isinstance(value, int):
        raise FusionModelError(f"model metadata {path}: {key} = {value!r}, expected an integer")
    return value


def _as_json(value: Any) -> Any:
    """A constant as models/export.py writes it to NAME.json: slices -> [start, stop], arrays -> lists."""
    if isinstance(value, slice):
        return [value.start, value.stop]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _as_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_as_json(v) for v in value]
    return value


def _same(a: Any, b: Any) -> bool:
    """Equal JSON values, numbers within float32 round-off."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
        return a == b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return bool(np.isclose(a, b, rtol=1e-6, atol=1e-9))
    return a == b


def check_encoding(meta: dict[str, Any], path: Path) -> None:
    """Refuse metadata whose sizes or encoding constants differ from this checkout's edge.fusion.encoding.

    NAME.json's "encoding" is `edge.fusion.encoding.encoding_constants()` at export time (models/export.py);
    it must equal this checkout's key for key, so a model trained on another encoding is never run with
    this one.
    """
    from edge.fusion import encoding

    for key, expected in (("n_input", encoding.N_INPUT), ("n_output", encoding.N_OUTPUT)):
        got = _meta_int(meta, key, path)
        if got != expected:
            raise FusionModelError(
                f"model {path.name}: {key} = {got}, but this checkout's encoding has {expected}; "
                "re-export the model with the current code"
            )
    shipped = meta.get("encoding")
    if not isinstance(shipped, dict):
        raise FusionModelError(f"model metadata {path} has no 'encoding' object of the encoding constants")
    ours = _as_json(encoding.encoding_constants())
    for key in sorted(set(shipped) | set(ours)):
        if key not in shipped or key not in ours or not _same(ours[key], shipped[key]):
            raise FusionModelError(
                f"model {path.name}: encoding constant {key} = {shipped.get(key, '<missing>')!r}, but this "
                f"checkout's edge.fusion.encoding has {ours.get(key, '<missing>')!r}; re-export the model "
                "with the current code"
            )


class FusionModel:
    """One loaded fusion model (an onnxruntime session) and its recurrent state."""

    def __init__(self, session: Any, meta: dict[str, Any], onnx_path: Path, precision: str) -> None:
        self.session = session
        self.meta = meta
        self.onnx_path = onnx_path
        self.precision = precision
        self.name = str(meta.get("name", onnx_path.name.split(".")[0]))
        self.n_input = _meta_int(meta, "n_input", onnx_path)
        self.n_output = _meta_int(meta, "n_output", onnx_path)
        self.n_state = _meta_int(meta, "n_state", onnx_path)
        # Trained with the body-shape input (else the mean-body ablation); from NAME.json's model_config.
        self.use_shape = bool((meta.get("model_config") or {}).get("use_shape", True))
        self._check_graph()
        # onnxruntime reads and writes these buffers in place (I/O binding): no allocation per step, which
        # took 70-80 us off a live (cache-cold) step. The state alternates between two buffers, each step
        # reading one and writing the other; `_state` is the one the next step reads.
        self._x = np.zeros((1, self.n_input), dtype=np.float32)  # (1, N_INPUT)
        self._y = np.zeros((1, self.n_output), dtype=np.float32)  # (1, N_OUTPUT)
        self._buffers = (np.zeros((1, self.n_state), np.float32), np.zeros((1, self.n_state), np.float32))
        self._bindings = (self._binding(0), self._binding(1))
        self._current = 0

    @classmethod
    def load(
        cls,
        path_or_name: str | Path,
        precision: Precision | None = None,
        model_dir: str | Path | None = None,
        check: bool = True,
    ) -> FusionModel:
        """Open a model by NAME (in `model_dir`, default edge.paths.model_dir()) or by a file path.

        `precision` picks NAME.int8.onnx ("int8", the default for a NAME) or NAME.onnx ("fp32"); a path
        to an .onnx file implies its own. `check` compares the metadata with edge.fusion.encoding.
        """
        import onnxruntime as ort

        files, implied = _files_for(path_or_name, model_dir)
        if precision is None:
            precision = implied or "int8"  # type: ignore[assignment]
        elif implied is not None and implied != precision:
            raise FusionModelError(f"{path_or_name} is the {implied} model, but precision={precision!r}")
        onnx_path = files.onnx(str(precision))
        if not onnx_path.is_file():
            raise FusionModelError(
                f"model file {onnx_path} does not exist; export one with "
                f"`python -m models.export --ckpt OUT/ckpt.pt --out {onnx_path.parent} --name {files.name}`"
            )
        meta = read_metadata(files.meta_json)
        if check:
            check_encoding(meta, files.meta_json)
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            session = ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own (non-Python-standard) exception types
            raise FusionModelError(f"onnxruntime could not load {onnx_path}: {exc}") from None
        meta.setdefault("name", files.name)
        return cls(session, meta, onnx_path, str(precision))

    def _check_graph(self) -> None:
        inputs = {i.name: i.shape for i in self.session.get_inputs()}
        outputs = {o.name: o.shape for o in self.session.get_outputs()}
        expected_in = {"x": self.n_input, "state_in": self.n_state}
        expected_out = {"y": self.n_output, "state_out": self.n_state}
        for kind, graph, expected in (("input", inputs, expected_in), ("output", outputs, expected_out)):
            if set(graph) != set(expected):
                raise FusionModelError(
                    f"{self.onnx_path}: graph {kind}s are {sorted(graph)}, expected {sorted(expected)}"
                )
            for name, width in expected.items():
                shape = graph[name]
                if len(shape) != 2 or shape[-1] != width:
                    raise FusionModelError(
                        f"{self.onnx_path}: {kind} {name!r} has shape {shape}, expected (1, {width}) "
                        "as NAME.json says"
                    )

    def _binding(self, read: int) -> Any:
        """The I/O binding of a step that reads the state from buffer `read` and writes the other."""
        binding = self.session.io_binding()
        for name, array in zip(INPUT_NAMES, (self._x, self._buffers[read]), strict=True):
            binding.bind_cpu_input(name, array)
        for name, array in zip(OUTPUT_NAMES, (self._y, self._buffers[1 - read]), strict=True):
            binding.bind_output(name, "cpu", 0, np.float32, list(array.shape), array.ctypes.data)
        return binding

    # --- state ------------------------------------------------------------------------------------------

    @property
    def _state(self) -> np.ndarray:
        """(1, N_STATE) the state the next step reads."""
        return self._buffers[self._current]

    def reset(self) -> None:
        """Zero the recurrent state (a new sequence / subject)."""
        self._state.fill(0.0)

    @property
    def state(self) -> np.ndarray:
        """(N_STATE,) a copy of the recurrent state."""
        return self._state[0].copy()

    @state.setter
    def state(self, value: np.ndarray) -> None:
        value = np.asarray(value, dtype=np.float32).reshape(-1)
        if value.shape != (self.n_state,):
            raise FusionModelError(f"state has shape {value.shape}, expected ({self.n_state},)")
        self._state[0] = value

    # --- running ----------------------------------------------------------------------------------------

    def step(self, x: np.ndarray) -> np.ndarray:
        """One frame: x (N_INPUT,) encoded inputs -> y (N_OUTPUT,) float32; the state moves on."""
        x = np.asarray(x)
        if x.shape != (self.n_input,):
            raise FusionModelError(f"x has shape {x.shape}, expected ({self.n_input},)")
        self._x[0] = x
        self.session.run_with_iobinding(self._bindings[self._current])
        self._current = 1 - self._current
        return self._y[0].copy()

    def run_sequence(self, x: np.ndarray, reset: bool = True) -> np.ndarray:
        """x (T, N_INPUT) -> y (T, N_OUTPUT), by `step` per frame (the live system's path)."""
        x = np.asarray(x)
        if x.ndim != 2 or x.shape[1] != self.n_input:
            raise FusionModelError(f"x has shape {x.shape}, expected (T, {self.n_input})")
        if reset:
            self.reset()
        y = np.empty((x.shape[0], self.n_output), dtype=np.float32)  # (T, N_OUTPUT)
        for t in range(x.shape[0]):
            y[t] = self.step(x[t])
        return y
