"""The trained methods of `sipose eval`: the fusion network plus the root tracker, and its two ablations.

- `fusion` (ours): per frame, the inputs are encoded (edge.fusion.encoding), the shipped int8 model
  `sipose_fusion` takes one step (edge.fusion.inference), its output is decoded, and the root tracker
  (edge.tracker) fuses the pelvis acceleration, the network's dT, its T (weighted by the mean trunk keypoint
  confidence) and the foot contact. Pose: the decoded local rotations of joints 1..23; joint 0 (the root
  orientation) is the pelvis IMU's, rot_world_from_root = rot_camera_from_world^T rot_camera_from_root =
  the pelvis pod's rot_world_from_bone. Root: the tracker's camera-frame estimate mapped to the world with
  the camera pose in EvalInputs; the tracker starts from the true initial root state, as the baselines do.
- `imu_only`: the same model and tracker with every keypoint confidence 0 (and p_C, p_R 0, as a real
  dropout delivers them) all the time: the camera absent.
- `no_shape`: the ablation `sipose_fusion_noshape`, trained and run with the mean body (use_shape=False).

This is the path the live runtime runs: encode and decode are pure per-frame functions, vectorised over
time here only to save Python overhead (the same numbers); the model and the tracker are stepped frame by
frame, causally. The feet's root-relative velocity for the tracker's contact update is the backward
difference of the decoded pose's FK, so it is causal too.

Registration: `register_fusion_methods()` (run on import of this module, which edge.eval.harness imports)
adds each method whose artifact exists in edge.paths.model_dir(); with no shipped model there are none and
`sipose eval` runs the baselines only. Sessions are opened on first use and cached.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edge.body.shape import MEAN_BODY
from edge.eval.methods import NEEDS_IMU, NEEDS_KEYPOINTS, EvalInputs, MethodError, Prediction, register_method
from edge.fusion.encoding import PELVIS, TRUNK
from edge.fusion.step import CONTACT_THRESHOLD, FusionPipeline
from edge.tracker import DEFAULT_TRACKER_SETTINGS, TrackerSettings

FUSION_MODEL_NAME = "sipose_fusion"
NO_SHAPE_MODEL_NAME = "sipose_fusion_noshape"
__all__ = ["CONTACT_THRESHOLD", "PELVIS", "TRUNK", "FusionPipeline"]  # re-exported: the live step


@dataclass(frozen=True)
class SequenceResult:
    """What the fusion pipeline produced for a sequence (T frames), camera frame unless named world."""

    rot_local: np.ndarray  # (T, 24, 3, 3), joint 0 = rot_world_from_root
    root_pos_camera_m: np.ndarray  # (T, 3) the tracker's
    root_pos_net_camera_m: np.ndarray  # (T, 3) the network's T
    contact_prob: np.ndarray  # (T, 2)


def frame_inputs(inputs: EvalInputs, use_shape: bool, camera: bool):
    """EvalInputs -> edge.fusion.encoding.FrameInputs (T leading); `camera=False` blanks the keypoints."""
    from edge.fusion.encoding import FrameInputs

    if inputs.imu is None:
        raise MethodError("the fusion methods need IMU data, got none")
    n = inputs.n_frames
    if camera:
        if inputs.stereo is None:
            raise MethodError("the fusion method needs stereo keypoints, got none")
        p_c_m, p_r_m, conf = inputs.stereo.p_c_m, inputs.stereo.p_r_m, inputs.stereo.conf
    else:
        p_c_m, p_r_m, conf = np.zeros((n, 17, 3)), np.zeros((n, 17, 3)), np.zeros((n, 17))
    bones = inputs.shape.bone_lengths_m if use_shape else MEAN_BODY.bone_lengths_m
    return FrameInputs(
        imu_rot_world_from_bone=inputs.imu.rot_world_from_bone(),
        imu_acc_world_mps2=inputs.imu.acc_world_mps2,
        rot_camera_from_world=inputs.rot_camera_from_world,
        p_c_m=p_c_m,
        p_r_m=p_r_m,
        conf=conf,
        bone_lengths_m=bones,
    )


_FIELD_NDIM = {  # trailing dims of each FrameInputs field (without leading dims)
    "imu_rot_world_from_bone": 3,
    "imu_acc_world_mps2": 2,
    "rot_camera_from_world": 2,
    "p_c_m": 2,
    "p_r_m": 2,
    "conf": 1,
    "bone_lengths_m": 1,
}


def frame_at(frames, t: int):
    """Frame t of a sequence's FrameInputs (fields without a time axis are shared as they are)."""
    from edge.fusion.encoding import FrameInputs

    values = {}
    for name, ndim in _FIELD_NDIM.items():
        value = np.asarray(getattr(frames, name))
        values[name] = value[t] if value.ndim > ndim else value
    return FrameInputs(**values)


def run_fusion(
    model,
    inputs: EvalInputs,
    use_shape: bool = True,
    camera: bool = True,
    tracker_settings: TrackerSettings = DEFAULT_TRACKER_SETTINGS,
) -> SequenceResult:
    """encode -> model.step per frame -> decode -> tracker over one sequence (see the module docstring):
    FusionPipeline.run, the live step's own code, from the true initial root state."""
    frames = frame_inputs(inputs, use_shape, camera)
    pipeline = FusionPipeline(model, inputs.shape, use_shape, tracker_settings)
    rot_cw = np.asarray(inputs.rot_camera_from_world, dtype=np.float64)
    t_cw = np.asarray(inputs.t_camera_from_world_m, dtype=np.float64)
    if inputs.floor_y_m is not None:
        pipeline.set_floor(rot_cw, t_cw, inputs.floor_y_m)
    pipeline.reset(rot_cw @ inputs.root_pos0_m + t_cw, rot_cw @ inputs.root_vel0_mps)
    out, root_cam, _ = pipeline.run(frames, 1.0 / inputs.fps)
    return SequenceResult(out.rot_local, root_cam, out.root_pos_camera_m, out.contact_prob)


@dataclass
class FusionMethod:
    """A `Method` running a fusion model NAME from a model folder (the session opened on first use)."""

    name: str
    model_name: str
    camera: bool
    model_dir: Path | None = None
    needs: frozenset[str] = frozenset({NEEDS_IMU, NEEDS_KEYPOINTS})
    tracker_settings: TrackerSettings = DEFAULT_TRACKER_SETTINGS
    doc: str = ""
    _model: object | None = field(default=None, repr=False)

    def model(self):
        """The loaded edge.fusion.inference.FusionModel (int8)."""
        if self._model is None:
            from edge.fusion.inference import FusionModel

            self._model = FusionModel.load(self.model_name, precision="int8", model_dir=self.model_dir)
        return self._model

    def use_shape(self) -> bool:
        """Whether the model was trained with the shape input (its NAME.json's model_config)."""
        return bool(self.model().use_shape)  # type: ignore[attr-defined]

    def run(self, inputs: EvalInputs) -> Prediction:
        result = run_fusion(self.model(), inputs, self.use_shape(), self.camera, self.tracker_settings)
        rot_cw = np.asarray(inputs.rot_camera_from_world, dtype=np.float64)
        # p_world = R^T (p_camera - t), row vectors
        root_world_m = (result.root_pos_camera_m - inputs.t_camera_from_world_m) @ rot_cw
        return Prediction(
            rot_local=result.rot_local,
            root_pos_m=root_world_m,
            contact=result.contact_prob > CONTACT_THRESHOLD,
        )


def fusion_methods(model_dir: str | Path | None = None) -> list[FusionMethod]:
    """The trained methods whose int8 artifact and metadata exist in `model_dir` (default model_dir())."""
    from edge.fusion.inference import model_files

    directory = None if model_dir is None else Path(model_dir)
    found: list[FusionMethod] = []
    for name, model_name, camera, needs, doc in (
        ("fusion", FUSION_MODEL_NAME, True, {NEEDS_IMU, NEEDS_KEYPOINTS}, "network + tracker (ours)"),
        ("imu_only", FUSION_MODEL_NAME, False, {NEEDS_IMU}, "the fusion model with the camera absent"),
        ("no_shape", NO_SHAPE_MODEL_NAME, True, {NEEDS_IMU, NEEDS_KEYPOINTS}, "mean-body ablation"),
    ):
        files = model_files(model_name, directory)
        if files.int8_onnx.is_file() and files.meta_json.is_file():
            found.append(FusionMethod(name, model_name, camera, directory, frozenset(needs), doc=doc))
    return found


def register_fusion_methods(model_dir: str | Path | None = None, replace: bool = True) -> list[str]:
    """Register every available trained method into edge.eval.methods; returns their names."""
    methods = fusion_methods(model_dir)
    for method in methods:
        register_method(method, replace=replace)
    return [m.name for m in methods]


register_fusion_methods()
