"""The live per-frame fusion step: encode -> model.step -> decode -> FK of the feet -> root tracker.

What the runtime runs once per tick (edge.pipeline) and what `sipose bench` times; edge.eval.fusion_methods
runs the same numbers over whole sequences (tested equal in tests/test_fusion_methods.py).
"""

from __future__ import annotations

import numpy as np

from edge.body.fk import forward_kinematics
from edge.body.sensor_sites import SENSOR_SITES
from edge.body.shape import MEAN_BODY, BodyShape
from edge.body.skeleton import FOOT_JOINTS
from edge.fusion.encoding import PELVIS, T_CENTRE_M, T_HALF_RANGE_M, X_SLICES
from edge.tracker import DEFAULT_TRACKER_SETTINGS, RootTracker, TrackerSettings

CONTACT_THRESHOLD = 0.5  # contact_prob above this is reported as contact


def position_measurement(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tracker's camera position measurement (..., 3) and its confidence (...,), read back from the
    network's encoded `root_meas` input x (..., N_INPUT) (edge.fusion.encoding.root_measurement: the root
    from the lifted hips and the pelvis pod), so a frame computes it once; confidence 0 (no update: a camera
    dropout) without both hips."""
    block = np.asarray(x[..., X_SLICES["root_meas"]], dtype=np.float64)
    return T_CENTRE_M + T_HALF_RANGE_M * block[..., :3], block[..., 3]


def pod_lever_camera_m(
    rot_camera_from_root: np.ndarray,
    pod_in_pelvis_m: np.ndarray,
    lever_before_camera_m: np.ndarray | None,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The pelvis pod's lever arm: (lever (T, 3) m, its velocity (T, 3) m/s), camera frame.

    lever = R_camera_from_root p_pod, the pod's point from the root joint (10 cm, on the back); its velocity
    by the backward difference from `lever_before_camera_m` (3,), the frame before (None at a start: at rest).
    `rot_camera_from_root` (T, 3, 3)."""
    lever = rot_camera_from_root @ pod_in_pelvis_m
    before = lever[:1] if lever_before_camera_m is None else lever_before_camera_m[None]
    return lever, np.diff(np.concatenate([before, lever]), axis=0) / dt_s


class FusionPipeline:
    """The live per-frame path: encode -> model.step -> decode -> FK of the feet -> tracker, one frame a call.

    The tracker runs on the pelvis pod's point, not on the root joint: the pod measures that point's
    acceleration, which differs from the root's by the lever arm's (a turn of the pelvis swings a pod 10 cm
    behind the root at 0.6 m/s in a pirouette). So the root's measurements (camera position, the network's
    dT, the planted foot) are moved to the pod by the lever (pod_lever_camera_m), and the estimate moved
    back. `run_fusion` gives the same numbers over a whole sequence (tested); this is what `sipose bench`
    times.
    """

    def __init__(
        self,
        model,
        shape: BodyShape,
        use_shape: bool | None = None,
        tracker_settings: TrackerSettings = DEFAULT_TRACKER_SETTINGS,
    ) -> None:
        """`use_shape` None: as the model was trained (FusionModel.use_shape)."""
        self.model = model
        self.use_shape = bool(getattr(model, "use_shape", True) if use_shape is None else use_shape)
        self.shape = shape if self.use_shape else MEAN_BODY
        self.tracker = RootTracker(tracker_settings)
        # the pelvis pod's point in the pelvis frame (edge.body.sensor_sites)
        self._pod_in_pelvis_m = SENSOR_SITES[PELVIS].point_in_bone_m(self.shape.offsets_m())
        self._feet_prev_camera_m: np.ndarray | None = None
        self._lever_before_camera_m: np.ndarray | None = None  # (3,): the last frame's lever
        self._reset_root: tuple[np.ndarray, np.ndarray | None] | None = None  # applied on the next frame
        self.root_uncertain = np.zeros(0, dtype=bool)  # the last `run`'s per frame: the tracker's flag

    def set_floor(
        self, rot_camera_from_world: np.ndarray, t_camera_from_world_m: np.ndarray, floor_y_m: float = 0.0
    ) -> None:
        """The calibrated floor, world y = floor_y_m (the calibration puts the world's origin on it), for
        the tracker (RootTracker.set_floor): up_camera = R e_y, and a point on the floor has
        up_camera . p_camera = floor_y_m + up_camera . t."""
        up = np.asarray(rot_camera_from_world, dtype=np.float64)[:, 1]
        t_m = np.asarray(t_camera_from_world_m, dtype=np.float64)
        self.tracker.set_floor(up, float(floor_y_m + up @ t_m))

    def reset(
        self, root_pos_camera_m: np.ndarray | None = None, root_vel_camera_mps: np.ndarray | None = None
    ) -> None:
        """A new sequence: zero the network state, restart the tracker (from a known root state if given)."""
        self.model.reset()
        self.tracker.reset()
        self._feet_prev_camera_m = None
        self._lever_before_camera_m = None
        # the tracker's state is the pod's: a known root state is moved there with the first frame's lever
        self._reset_root = None if root_pos_camera_m is None else (root_pos_camera_m, root_vel_camera_mps)

    def step(self, frame, dt_s: float):
        """One frame (edge.fusion.encoding.FrameInputs without leading dims) -> (FrameOutputs, root (3,))."""
        out, root_cam_m, _ = self.run(frame, dt_s, single=True)
        return out, root_cam_m

    def run(self, frames, dt_s: float, single: bool = False):
        """Frames (FrameInputs with a leading time axis T; the camera pose and the bone lengths may be
        shared) -> (FrameOutputs (T, ...), root (T, 3), root velocity (T, 3)), camera frame: the same
        numbers as `step` on each frame in turn (the model's state, the tracker and the feet's previous
        position carry over), with encode, decode and FK vectorised over the frames.
        `single`: one frame without the time axis (what `step` passes)."""
        from edge.fusion.encoding import decode, encode

        x = encode(frames, use_shape=self.use_shape)  # (T, N_INPUT) or (N_INPUT,)
        y = self.model.step(x) if single else np.stack([self.model.step(xi) for xi in x])
        rot_world_from_root = np.asarray(frames.imu_rot_world_from_bone)[..., PELVIS, :, :]
        out = decode(y, rot_world_from_root)
        rot_cw = np.asarray(frames.rot_camera_from_world, dtype=np.float64)
        rot_local = out.rot_local[None] if single else out.rot_local
        pos_rel_m, _ = forward_kinematics(rot_local, self.shape, joints=FOOT_JOINTS)  # (T, 24, 3), feet only
        rot_cw_t = np.swapaxes(rot_cw, -1, -2)
        feet_cam_m = pos_rel_m[:, list(FOOT_JOINTS)] @ rot_cw_t  # (T, 2, 3); rows: R p
        prev = feet_cam_m[:1] if self._feet_prev_camera_m is None else self._feet_prev_camera_m[None]
        foot_vel_mps = np.diff(np.concatenate([prev, feet_cam_m]), axis=0) / dt_s
        self._feet_prev_camera_m = feet_cam_m[-1]
        acc_world = np.asarray(frames.imu_acc_world_mps2, dtype=np.float64)[..., PELVIS, :]
        acc_pod_cam = acc_world[..., None, :] @ rot_cw_t  # (..., 1, 3)
        acc_pod_cam = acc_pod_cam[..., 0, :]
        rot_camera_from_root = rot_cw @ rot_world_from_root
        t_meas, conf_mean = position_measurement(x)
        if single:
            acc_pod_cam, rot_camera_from_root = acc_pod_cam[None], rot_camera_from_root[None]
            t_meas, conf_mean = t_meas[None], conf_mean[None]
            vel_net, contact = out.root_vel_camera_mps[None], out.contact_prob[None]
        else:
            vel_net, contact = out.root_vel_camera_mps, out.contact_prob
        lever_m, lever_vel_mps = pod_lever_camera_m(
            rot_camera_from_root, self._pod_in_pelvis_m, self._lever_before_camera_m, dt_s
        )
        self._lever_before_camera_m = lever_m[-1]
        if self._reset_root is not None:
            pos0, vel0 = self._reset_root
            self.tracker.reset(pos0 + lever_m[0], None if vel0 is None else vel0 + lever_vel_mps[0])
            self._reset_root = None
        # the root's measurements moved to the pod's point
        pod_meas_m, vel_pod_mps = t_meas + lever_m, vel_net + lever_vel_mps
        foot_vel_rel_pod_mps = foot_vel_mps - lever_vel_mps[:, None, :]
        feet_rel_pod_m = feet_cam_m - lever_m[:, None, :]
        root_cam_m = np.empty((len(foot_vel_mps), 3))
        root_vel_mps = np.empty((len(foot_vel_mps), 3))
        self.root_uncertain = np.empty(len(foot_vel_mps), dtype=bool)  # position std past uncertain_std_m
        tracker = self.tracker
        for t in range(len(foot_vel_mps)):
            root_cam_m[t] = tracker.update(
                acc_pod_cam[t], pod_meas_m[t], vel_pod_mps[t], float(conf_mean[t]), contact[t], dt_s,
                foot_vel_rel_pod_mps[t], feet_rel_pod_m[t],
            )  # fmt: skip
            root_vel_mps[t] = tracker.root_vel_camera_mps
            self.root_uncertain[t] = tracker.root_uncertain
        root_cam_m -= lever_m  # the pod's point back to the root
        root_vel_mps -= lever_vel_mps
        if single:
            return out, root_cam_m[0], root_vel_mps[0]
        return out, root_cam_m, root_vel_mps
