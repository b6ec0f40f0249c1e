"""edge.fusion.step: the tracker on the pelvis pod's point, the root moved there and back by the lever arm."""

from __future__ import annotations

import numpy as np

from edge.body.rotations import axis_angle_to_matrix
from edge.body.sensor_sites import SENSOR_SITES
from edge.body.shape import MEAN_BODY
from edge.body.skeleton import IMU_SITE_ORDER
from edge.fusion.step import pod_lever_camera_m
from edge.tracker import RootTracker

FPS = 60.0
PELVIS = IMU_SITE_ORDER.index("pelvis")


def _spin(omega_rad_s: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A subject turning about the vertical through the root joint, which stays at the origin: the pelvis
    rotations (n, 3, 3) and the pod's exact acceleration (n, 3) (centripetal), from the frame before on."""
    t_s = np.arange(-1, n) * (1.0 / FPS)
    rot = axis_angle_to_matrix(np.outer(omega_rad_s * t_s, [0.0, 1.0, 0.0]))  # Y up
    pod_m = rot @ SENSOR_SITES[PELVIS].point_in_bone_m(MEAN_BODY.offsets_m())
    return rot, -(omega_rad_s**2) * pod_m


def test_the_lever_is_the_site_tables_pod_point_and_its_velocity_chains() -> None:
    rot, _ = _spin(2.0 * np.pi, 10)
    pod_in_pelvis_m = SENSOR_SITES[PELVIS].point_in_bone_m(MEAN_BODY.offsets_m())
    np.testing.assert_allclose(pod_in_pelvis_m, [0.0, 0.0, -0.10])  # on the back
    lever, vel = pod_lever_camera_m(rot[1:], pod_in_pelvis_m, None, 1.0 / FPS)
    np.testing.assert_allclose(lever, rot[1:] @ pod_in_pelvis_m)
    np.testing.assert_allclose(vel[0], 0.0)  # a start is at rest
    np.testing.assert_allclose(np.linalg.norm(vel[1:], axis=1), 2.0 * np.pi * 0.1, rtol=0.01)  # omega r
    # frame by frame with the lever before each: the same numbers as the whole sequence
    one_by_one = [
        pod_lever_camera_m(rot[t : t + 1], pod_in_pelvis_m, lever[t - 2], 1.0 / FPS)[1][0]
        for t in range(2, 11)
    ]  # rot[t]'s lever is lever[t - 1]
    np.testing.assert_allclose(np.array(one_by_one), vel[1:], atol=1e-12)


def test_a_spin_on_the_spot_leaves_the_root_still_through_a_dropout() -> None:
    # One revolution a second for 2 s with the camera out: the pod, 10 cm behind the root, feels 4 m/s^2 of
    # centripetal acceleration; tracking the pod's point and moving back by the lever, the root stays put.
    # The same acceleration taken as the root's (the tracker before the lever) sends it off.
    omega, n, dt_s = 2.0 * np.pi, 120, 1.0 / FPS
    rot, acc_pod = _spin(omega, n)
    pod_in_pelvis_m = SENSOR_SITES[PELVIS].point_in_bone_m(MEAN_BODY.offsets_m())
    lever, lever_vel = pod_lever_camera_m(rot[1:], pod_in_pelvis_m, rot[0] @ pod_in_pelvis_m, dt_s)
    no_contact, unseen = np.zeros(2), 0.0
    on_pod, as_root = RootTracker(), RootTracker()
    lever_before = rot[0] @ pod_in_pelvis_m  # the pod's point and velocity in the frame before the first
    on_pod.reset(lever_before, omega * np.cross([0.0, 1.0, 0.0], lever_before))
    as_root.reset(np.zeros(3), np.zeros(3))
    root_m, naive_m = [], []
    for t in range(n):
        # the network's dT (zero: the root stands), moved to the pod's point as FusionPipeline.run does
        pod = on_pod.update(acc_pod[t + 1], lever[t], lever_vel[t], unseen, no_contact, dt_s)
        root_m.append(pod - lever[t])
        naive_m.append(as_root.update(acc_pod[t + 1], np.zeros(3), np.zeros(3), unseen, no_contact, dt_s))
    assert np.abs(acc_pod).max() > 3.9
    root_err_m, naive_err_m = np.linalg.norm(root_m, axis=1).max(), np.linalg.norm(naive_m, axis=1).max()
    assert root_err_m < 0.015  # measured 0.0099: the dT's backward difference lags half a frame
    assert naive_err_m > 5 * root_err_m  # measured 0.067
