"""The root tracker (edge.tracker) on synthetic trajectories with known truth."""

from __future__ import annotations

import numpy as np
import pytest

from edge.tracker import RootTracker, TrackerError, TrackerSettings

FPS = 60.0
DT_S = 1.0 / FPS
# The filter's noise figures matched to these scenes' (T noise 3 cm, dT noise 0.1 m/s, an exact planted
# foot); the shipped defaults are tuned to the fusion model's real errors instead (edge/tracker.py).
# The scenes' own noises (their acceleration: 0.1 m/s^2 white plus a 0.07 m/s^2 bias, so a loose 1.0)
MATCHED = TrackerSettings(
    acc_noise_mps2=1.0,
    pos_noise_m=0.03,
    vel_noise_mps=0.1,
    contact_vel_noise_mps=0.05,
    max_correction_mps=1.0,
)


def _walk(n_frames: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A curved walk in the camera frame: position (T, 3), velocity (T, 3), acceleration (T, 3)."""
    t = np.arange(n_frames) * DT_S
    w = 2 * np.pi * 0.3
    pos = np.stack([0.8 * np.sin(w * t), 0.05 * np.sin(4 * w * t), 4.0 + 0.6 * np.cos(w * t)], axis=1)
    vel = np.stack([0.8 * w * np.cos(w * t), 0.2 * w * np.cos(4 * w * t), -0.6 * w * np.sin(w * t)], axis=1)
    acc = np.stack(
        [-0.8 * w**2 * np.sin(w * t), -0.8 * w**2 * np.sin(4 * w * t), -0.6 * w**2 * np.cos(w * t)], axis=1
    )
    return pos, vel, acc


def _run(
    tracker: RootTracker,
    acc: np.ndarray,
    t_net: np.ndarray,
    dt_net: np.ndarray,
    conf: np.ndarray,
    contact: np.ndarray | None = None,
    foot_vel: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    n = acc.shape[0]
    contact = np.zeros((n, 2)) if contact is None else contact
    out = np.empty((n, 3))
    corrections = np.empty(n)
    for i in range(n):
        out[i] = tracker.update(
            acc[i], t_net[i], dt_net[i], float(conf[i]), contact[i], DT_S,
            None if foot_vel is None else foot_vel[i],
        )  # fmt: skip
        corrections[i] = tracker.last_pos_correction_m
    return out, corrections


def test_constant_velocity_is_recovered() -> None:
    rng = np.random.default_rng(0)
    n = 300
    v_true = np.array([0.5, 0.0, -0.3])
    pos = np.array([0.2, 0.9, 3.0]) + np.arange(n)[:, None] * DT_S * v_true
    acc = rng.normal(0, 0.05, (n, 3))
    t_net = pos + rng.normal(0, 0.03, (n, 3))
    dt_net = v_true + rng.normal(0, 0.1, (n, 3))
    tracker = RootTracker(MATCHED)
    est, _ = _run(tracker, acc, t_net, dt_net, np.full(n, 0.9))
    np.testing.assert_allclose(tracker.root_vel_camera_mps, v_true, atol=0.05)
    err_cm = 100 * np.linalg.norm(est[60:] - pos[60:], axis=1)
    assert err_cm.mean() < 2.0, err_cm.mean()
    # the filter beats the raw network T it is given
    assert err_cm.mean() < 100 * np.linalg.norm(t_net[60:] - pos[60:], axis=1).mean()


def _dropout_scene(seed: int) -> dict[str, np.ndarray]:
    """6 s: camera on for 2 s, out for 2 s (t_net garbage, conf 0), back for 2 s; dT biased in dropout."""
    rng = np.random.default_rng(seed)
    n = int(6 * FPS)
    pos, vel, acc_true = _walk(n, rng)
    out = np.zeros(n, dtype=bool)
    out[int(2 * FPS) : int(4 * FPS)] = True
    acc = acc_true + np.array([0.05, -0.03, 0.04]) + rng.normal(0, 0.1, (n, 3))
    t_net = pos + rng.normal(0, 0.03, (n, 3))
    t_net[out] = pos[out] + np.array([0.5, -0.3, 1.0])  # what a network guesses without the camera
    dt_net = vel + rng.normal(0, 0.1, (n, 3))
    dt_net[out] += np.array([0.08, 0.0, -0.1])  # the IMU-only velocity is biased
    conf = np.where(out, 0.0, 0.85)
    return {"pos": pos, "vel": vel, "acc": acc, "t_net": t_net, "dt_net": dt_net, "conf": conf, "out": out}


def test_two_second_dropout_is_carried_with_bounded_drift() -> None:
    scene = _dropout_scene(1)
    tracker = RootTracker(MATCHED)
    tracker.reset(scene["pos"][0])
    est, _ = _run(tracker, scene["acc"], scene["t_net"], scene["dt_net"], scene["conf"])
    err_cm = 100 * np.linalg.norm(est - scene["pos"], axis=1)
    out = scene["out"]
    # the dT bias of 0.13 m/s over 2 s alone would be 26 cm: the filter stays at or under that
    assert err_cm[out].max() < 30.0, err_cm[out].max()
    assert err_cm[out].mean() < 15.0, err_cm[out].mean()
    # the garbage T of the dropout (more than 1 m off) never reached the state
    assert err_cm.max() < 30.0


def test_an_acceleration_bias_is_learnt_with_the_camera_and_taken_out_in_a_dropout() -> None:
    # The pod's tilt error leaks gravity into its acceleration: a slowly varying bias. 10 s with the camera,
    # then 2 s without, dT uninformative (std 3 m/s, as far off as the network's can be).
    rng = np.random.default_rng(4)
    n, n_out = int(12 * FPS), int(2 * FPS)
    pos, vel, acc_true = _walk(n, rng)
    bias = np.array([0.09, -0.02, -0.07])  # m/s^2: 0.5 deg of tilt is 0.09
    acc = acc_true + bias + rng.normal(0, 0.05, (n, 3))
    t_net = pos + rng.normal(0, 0.03, (n, 3))
    conf = np.where(np.arange(n) < n - n_out, 0.85, 0.0)
    dt_net = vel + rng.normal(0, 3.0, (n, 3))
    common = dict(acc_noise_mps2=0.05, pos_noise_m=0.03, vel_noise_mps=3.0)
    with_bias = RootTracker(TrackerSettings(**common))
    without = RootTracker(TrackerSettings(**common, acc_bias_std_mps2=0.0, acc_bias_walk_mps2_per_sqrt_s=0.0))
    errs = []
    for tracker in (with_bias, without):
        tracker.reset(pos[0], vel[0])
        est, _ = _run(tracker, acc, t_net, dt_net, conf)
        errs.append(100 * np.linalg.norm(est[-n_out:] - pos[-n_out:], axis=1).mean())
    np.testing.assert_allclose(with_bias.acc_bias_camera_mps2, bias, atol=0.03)
    np.testing.assert_allclose(without.acc_bias_camera_mps2, 0.0)  # no bias state: the old filter
    assert errs[0] < 0.5 * errs[1], errs


def test_camera_return_converges_without_a_jump() -> None:
    scene = _dropout_scene(2)
    settings = MATCHED
    tracker = RootTracker(settings)
    tracker.reset(scene["pos"][0])
    est, corrections = _run(tracker, scene["acc"], scene["t_net"], scene["dt_net"], scene["conf"])
    back = int(4 * FPS)
    err_cm = 100 * np.linalg.norm(est - scene["pos"], axis=1)
    assert err_cm[back - 1] > 5.0  # there is something to converge back from
    # no frame's T correction exceeds the per-frame limit
    limit_m = settings.max_correction_mps * DT_S
    assert corrections.max() <= limit_m + 1e-12
    # the estimate's per-frame step never departs from the true step by more than the limit plus noise
    step_err_m = np.linalg.norm(np.diff(est - scene["pos"], axis=0), axis=1)
    assert step_err_m[back - 1 :].max() < limit_m + 0.01
    # and it converges back within a second
    assert err_cm[back + int(FPS) :].mean() < 3.0, err_cm[back + int(FPS) :].mean()


def test_foot_contact_corrects_a_biased_velocity() -> None:
    rng = np.random.default_rng(3)
    n = 240
    v_true = np.array([0.6, 0.0, 0.2])
    pos = np.array([0.0, 0.9, 3.0]) + np.arange(n)[:, None] * DT_S * v_true
    acc = rng.normal(0, 0.05, (n, 3))
    dt_net = v_true + np.array([0.3, 0.0, -0.2])  # a biased network dT
    conf = np.zeros(n)  # camera out: only velocity information
    contact = np.tile([1.0, 0.0], (n, 1))
    foot_vel = np.stack([-v_true, np.zeros(3)])[None].repeat(n, axis=0)  # the planted left foot
    plain = RootTracker(MATCHED)
    plain.reset(pos[0], v_true)
    est_plain, _ = _run(plain, acc, pos, np.tile(dt_net, (n, 1)), conf)
    with_contact = RootTracker(MATCHED)
    with_contact.reset(pos[0], v_true)
    est_contact, _ = _run(with_contact, acc, pos, np.tile(dt_net, (n, 1)), conf, contact, foot_vel)
    err_plain = np.linalg.norm(est_plain[-1] - pos[-1])
    err_contact = np.linalg.norm(est_contact[-1] - pos[-1])
    assert err_contact < 0.3 * err_plain, (err_contact, err_plain)


def test_low_confidence_weighs_t_less() -> None:
    def first_step(conf: float) -> float:
        tracker = RootTracker(MATCHED)
        tracker.reset(np.zeros(3))
        est = tracker.update(np.zeros(3), np.array([0.01, 0, 0]), np.zeros(3), conf, np.zeros(2), DT_S)
        return float(est[0])

    assert 0 < first_step(0.2) < first_step(0.9)
    assert first_step(0.0) == 0.0  # dropout: no update at all


def test_bad_settings_and_inputs_are_refused() -> None:
    with pytest.raises(TrackerError, match="pos_noise_m"):
        TrackerSettings(pos_noise_m=0.0)
    with pytest.raises(TrackerError, match="acc_noise_mps2"):
        TrackerSettings(acc_noise_mps2=-1.0)
    with pytest.raises(TrackerError, match="return_gain"):
        TrackerSettings(return_gain=0.5)
    tracker = RootTracker(MATCHED)
    with pytest.raises(TrackerError, match="dt_s"):
        tracker.update(np.zeros(3), np.zeros(3), np.zeros(3), 1.0, np.zeros(2), 0.0)
    with pytest.raises(TrackerError, match="t_net"):
        tracker.update(np.zeros(3), np.array([np.nan, 0, 0]), np.zeros(3), 1.0, np.zeros(2), DT_S)
    with pytest.raises(TrackerError, match="contact_prob"):
        tracker.update(np.zeros(3), np.zeros(3), np.zeros(3), 1.0, np.zeros(3), DT_S)


def test_the_filter_steps_are_filterpys() -> None:
    """kf_predict / kf_update are filterpy's 9-state KalmanFilter.predict / update (Joseph form) for the
    tracker's isotropic noises and block-selecting H, written per axis: the same state and covariance,
    step after step."""
    from filterpy.kalman import KalmanFilter

    from edge.tracker import POS, VEL, axis_cov_matrix, kf_predict, kf_update

    rng = np.random.default_rng(11)
    reference = KalmanFilter(dim_x=9, dim_z=3)
    root = rng.normal(size=(3, 3))
    cov_axis = root @ root.T + 0.1 * np.eye(3)  # any SPD 3 x 3, shared by the axes
    reference.x, reference.P = rng.normal(size=(9, 1)), np.kron(cov_axis, np.eye(3))
    x = tuple(tuple(reference.x[3 * b : 3 * b + 3, 0]) for b in range(3))
    cov = tuple(cov_axis[i, j] for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))
    eye3, zeros3 = np.eye(3), np.zeros((3, 3))
    h_pos, h_vel = np.hstack([eye3, zeros3, zeros3]), np.hstack([zeros3, eye3, zeros3])
    for _ in range(300):
        acc, dt_s = rng.normal(size=3), float(rng.uniform(0.005, 0.05))
        noise, walk = float(rng.uniform(0.1, 5)), float(rng.uniform(0.0, 0.1))
        f_mat = np.kron([[1.0, dt_s, -0.5 * dt_s**2], [0.0, 1.0, -dt_s], [0.0, 0.0, 1.0]], eye3)
        b_mat = np.vstack([0.5 * dt_s**2 * eye3, dt_s * eye3, zeros3])
        q_mat = (b_mat @ b_mat.T) * noise**2
        q_mat[6:, 6:] += eye3 * walk**2 * dt_s
        reference.predict(u=acc[:, None], B=b_mat, F=f_mat, Q=q_mat)
        x, cov = kf_predict(x, cov, tuple(acc), dt_s, noise, walk)
        for block in (VEL, POS) if rng.random() < 0.5 else (POS,):
            z, var = rng.normal(size=3), float(rng.uniform(1e-4, 1.0))
            reference.update(z[:, None], R=eye3 * var, H=h_pos if block == POS else h_vel)
            x, cov = kf_update(x, cov, tuple(z), var, block)
        np.testing.assert_allclose(np.concatenate(x), reference.x[:, 0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(np.kron(axis_cov_matrix(cov), eye3), reference.P, rtol=1e-9, atol=1e-12)


def test_the_tracker_is_filterpys_filter() -> None:
    """A whole RootTracker run (contact, dropout, the return ramp, the correction limit) against filterpy's
    9-state filter fed the same predicts and updates: the per-axis covariance loses nothing."""
    from filterpy.kalman import KalmanFilter

    scene = _dropout_scene(5)
    settings = TrackerSettings(max_correction_mps=3.0, return_max_correction_mps=1.0)
    tracker = RootTracker(settings)
    tracker.reset(scene["pos"][0], scene["vel"][0])
    reference = KalmanFilter(dim_x=9, dim_z=3)
    reference.x = np.r_[scene["pos"][0], scene["vel"][0], np.zeros(3)][:, None]
    reference.P = np.diag(
        [settings.initial_pos_std_m**2] * 3
        + [settings.initial_vel_std_mps**2] * 3
        + [settings.acc_bias_std_mps2**2] * 3
    )
    eye3, zeros3 = np.eye(3), np.zeros((3, 3))
    h_pos, h_vel = np.hstack([eye3, zeros3, zeros3]), np.hstack([zeros3, eye3, zeros3])
    f_mat = np.kron([[1.0, DT_S, -0.5 * DT_S**2], [0.0, 1.0, -DT_S], [0.0, 0.0, 1.0]], eye3)
    b_mat = np.vstack([0.5 * DT_S**2 * eye3, DT_S * eye3, zeros3])
    q_mat = (b_mat @ b_mat.T) * settings.acc_noise_mps2**2
    q_mat[6:, 6:] += eye3 * settings.acc_bias_walk_mps2_per_sqrt_s**2 * DT_S
    contact = np.zeros((len(scene["acc"]), 2))
    contact[::3, 0] = 0.9  # a planted foot every third frame, with the dT form of the pseudo-measurement
    since_return_s, dropout_s, returning = np.inf, 0.0, False
    for i in range(len(scene["acc"])):
        tracker.update(scene["acc"][i], scene["t_net"][i], scene["dt_net"][i], float(scene["conf"][i]),
                       contact[i], DT_S)  # fmt: skip
        reference.predict(u=scene["acc"][i][:, None], B=b_mat, F=f_mat, Q=q_mat)
        predicted = reference.x.copy()  # the correction limit counts from here: all of a frame's updates
        reference.update(scene["dt_net"][i][:, None], R=eye3 * settings.vel_noise_mps**2, H=h_vel)
        if contact[i, 0] > settings.contact_threshold:
            reference.update(scene["dt_net"][i][:, None], R=eye3 * settings.contact_vel_noise_mps**2, H=h_vel)
        conf = float(scene["conf"][i])
        limit_m = (settings.return_max_correction_mps if returning else settings.max_correction_mps) * DT_S
        if conf >= settings.dropout_conf:
            if dropout_s >= settings.return_after_dropout_s:
                since_return_s, returning = 0.0, True
                limit_m = settings.return_max_correction_mps * DT_S
            dropout_s = 0.0
            inflation = (
                settings.return_gain ** (1 - since_return_s / settings.return_ramp_s)
                if since_return_s < settings.return_ramp_s
                else 1.0
            )
            r_mat = eye3 * (settings.pos_noise_m / conf) ** 2 * inflation
            x_pre, p_pre = reference.x.copy(), reference.P.copy()
            reference.update(scene["t_net"][i][:, None], R=r_mat, H=h_pos)
            if np.linalg.norm(reference.x[:3, 0] - predicted[:3, 0]) <= limit_m:
                returning = False
            elif returning:
                # catching up: the gain on the position rows only, P by the Joseph form (exact for any gain)
                gain = p_pre @ h_pos.T @ np.linalg.inv(h_pos @ p_pre @ h_pos.T + r_mat)
                gain[3:] = 0.0
                i_kh = np.eye(9) - gain @ h_pos
                reference.x = x_pre + gain @ (scene["t_net"][i][:, None] - h_pos @ x_pre)
                reference.P = i_kh @ p_pre @ i_kh.T + gain @ r_mat @ gain.T
            since_return_s += DT_S
        else:
            dropout_s += DT_S
        step_m = np.linalg.norm(reference.x[:3, 0] - predicted[:3, 0])
        if step_m > limit_m:
            reference.x = predicted + (reference.x - predicted) * (limit_m / step_m)
        np.testing.assert_allclose(tracker.root_pos_camera_m, reference.x[:3, 0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(tracker.root_vel_camera_mps, reference.x[3:6, 0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(tracker.acc_bias_camera_mps2, reference.x[6:, 0], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(tracker.covariance, reference.P, rtol=1e-9, atol=1e-12)


# The camera frame of these scenes: y is down (OpenCV), so the world's up is -y; the floor at y = 1.0 m.
UP_CAMERA = np.array([0.0, -1.0, 0.0])
FLOOR_M = -1.0  # up . p on the floor
FEET_REL_M = np.array([[0.1, 0.9, 0.0], [-0.1, 0.9, 0.0]])  # 0.9 m below the tracked point: standing


def test_bad_imu_input_in_a_long_dropout_is_no_free_fall() -> None:
    """The issue's case: the camera gone, the IMU reporting a steady 9.81 m/s^2 downward (a lost gravity
    compensation) and the network's dT fooled too. Without the floor the root falls (at the speed limit);
    with it, it stays on the floor and under the speed limit, and the state says it is uncertain."""
    settings = TrackerSettings()
    tracker = RootTracker(settings)
    tracker.set_floor(UP_CAMERA, FLOOR_M)
    start = np.array([0.0, 0.1, 3.0])  # feet exactly on the floor: 0.1 + 0.9 = 1.0
    tracker.reset(start, np.zeros(3))
    n = int(12 * FPS)
    acc_down = -9.81 * UP_CAMERA
    dt_down = -3.0 * UP_CAMERA  # a network fooled by the same input
    heights, speeds, uncertain = np.empty(n), np.empty(n), np.empty(n, dtype=bool)
    for i in range(n):
        pos = tracker.update(acc_down, np.zeros(3), dt_down, 0.0, np.zeros(2), DT_S, None, FEET_REL_M)
        heights[i] = min(UP_CAMERA @ (pos + f) - FLOOR_M for f in FEET_REL_M)
        speeds[i] = np.linalg.norm(tracker.root_vel_camera_mps)
        uncertain[i] = tracker.root_uncertain
    assert heights.min() >= -1e-9, heights.min()  # never below the floor
    assert speeds.max() <= settings.max_speed_mps + 1e-9
    assert uncertain[-1] and not uncertain[0]
    # without a floor the same input falls freely (what the floor prevents)
    free = RootTracker(settings)
    free.reset(start, np.zeros(3))
    for _ in range(n):
        pos = free.update(acc_down, np.zeros(3), dt_down, 0.0, np.zeros(2), DT_S)
    assert UP_CAMERA @ pos < -10.0


def test_a_planted_foot_holds_the_height_through_a_dropout() -> None:
    """A network dT biased upward in a 5 s dropout: the planted foot pulled to the floor (floor_gain_per_s)
    keeps the root's height within a few cm, where the filter alone drifts by tens of cm."""
    n = int(5 * FPS)
    acc = np.zeros((n, 3))
    dt_net = 0.15 * UP_CAMERA  # m/s, the network's error
    contact = np.tile([0.9, 0.1], (n, 1))
    start = np.array([0.0, 0.1, 3.0])

    def final_height_error_m(with_floor: bool) -> float:
        tracker = RootTracker(
            TrackerSettings(
                acc_bias_std_mps2=0.0,
                acc_bias_walk_mps2_per_sqrt_s=0.0,
                floor_gain_per_s=10.0,  # off by default: a subject may stand on a box
                contact_slide_mps=0.0,  # the filter alone
            )
        )
        if with_floor:
            tracker.set_floor(UP_CAMERA, FLOOR_M)
        tracker.reset(start, np.zeros(3))
        for i in range(n):
            pos = tracker.update(acc[i], np.zeros(3), dt_net, 0.0, contact[i], DT_S, None, FEET_REL_M)
        return abs(float(UP_CAMERA @ (pos - start)))

    assert final_height_error_m(True) < 0.03
    assert final_height_error_m(False) > 0.3


def test_a_long_dropouts_error_is_corrected_a_bounded_step_at_a_time() -> None:
    """12 s without the camera leave the root 1 m off; when the camera returns the root walks back at most
    max_correction_mps * dt a frame beyond the motion, never in a jump, and the uncertain flag clears."""
    settings = TrackerSettings()
    tracker = RootTracker(settings)
    true_pos = np.array([0.0, 0.1, 3.0])
    tracker.reset(true_pos + np.array([1.0, 0.0, 0.0]), np.zeros(3))  # where the dropout left it
    for _ in range(int(12 * FPS)):
        tracker.update(np.zeros(3), np.zeros(3), np.zeros(3), 0.0, np.zeros(2), DT_S)
    assert tracker.root_uncertain
    steps = []
    pos_before = tracker.root_pos_camera_m
    for _ in range(int(3 * FPS)):
        pos = tracker.update(np.zeros(3), true_pos, np.zeros(3), 0.9, np.zeros(2), DT_S)
        steps.append(np.linalg.norm(pos - pos_before))
        pos_before = pos
    assert max(steps) <= settings.return_max_correction_mps * DT_S + 1e-9
    assert max(steps) > 0.5 * settings.return_max_correction_mps * DT_S  # it does correct
    assert np.linalg.norm(pos - true_pos) < 0.05
    assert not tracker.root_uncertain


def test_floor_and_physics_settings_are_checked() -> None:
    tracker = RootTracker()
    with pytest.raises(TrackerError, match="unit vector"):
        tracker.set_floor(np.zeros(3), 0.0)
    with pytest.raises(TrackerError, match="max_speed_mps"):
        TrackerSettings(max_speed_mps=0.0)
    tracker.set_floor(UP_CAMERA, FLOOR_M)
    tracker.reset()  # the floor is kept over a reset
    assert tracker._floor is not None
    tracker.set_floor(None)
    assert tracker._floor is None


def test_the_planted_foot_is_locked_in_the_output_not_in_the_filter() -> None:
    """Standing on the left foot, then on the right, then lifting both, while the pose's feet (relative to the
    root) jitter by 2 cm a frame: the output's planted foot moves at most contact_slide_mps * dt a frame; the
    output never jumps (from foot to foot, or back to the filter once no foot is planted: it departs from
    the filter's motion by at most that per frame); the filter itself runs as it would without the lock."""
    rng = np.random.default_rng(11)
    n = 160
    settings = TrackerSettings(contact_slide_mps=0.5)  # the lock is off by default
    slide_m = settings.contact_slide_mps * DT_S
    locked, free = RootTracker(settings), RootTracker(TrackerSettings(contact_slide_mps=0.0))
    root = np.array([0.0, 0.1, 3.0])
    feet = FEET_REL_M + rng.normal(0.0, 0.02, (n, 2, 3))  # the network's jittery pose
    contact = np.tile([0.9, 0.1], (n, 1))
    contact[60:100] = [0.1, 0.9]  # the right foot planted
    contact[100:] = [0.1, 0.1]  # both lifted
    out, filt = np.empty((n, 3)), np.empty((n, 3))
    for tracker in (locked, free):
        tracker.reset(root, np.zeros(3))
    for i in range(n):
        t_meas = root + rng.normal(0.0, 0.01, 3)
        args = (np.zeros(3), t_meas, np.zeros(3), 0.9, contact[i], DT_S, None, feet[i])
        out[i] = locked.update(*args)
        free.update(*args)
        filt[i] = locked.filter_pos_camera_m
        np.testing.assert_allclose(filt[i], free.filter_pos_camera_m, atol=1e-12)
    for first, last, foot in ((0, 60, 0), (60, 100, 1)):
        foot_m = out[first:last] + feet[first:last, foot]
        assert np.linalg.norm(np.diff(foot_m, axis=0), axis=1).max() <= slide_m + 1e-12
    # no jump: from foot to foot (frame 60) and once no foot is planted (from frame 100) each frame departs
    # from the filter's own motion by at most slide_m (while locked it follows the planted foot instead)
    departure_m = np.linalg.norm(np.diff(out - filt, axis=0), axis=1)  # [i] is frame i + 1
    assert departure_m[59] <= slide_m + 1e-12 and departure_m[99:].max() <= slide_m + 1e-12
    assert departure_m[:59].max() > 2 * slide_m  # (locked, the root follows the jittery foot)
    offset_m = np.linalg.norm(out - filt, axis=1)
    assert offset_m[60] > 2 * slide_m  # the lock had taken the output off the filter...
    assert np.all(np.diff(offset_m[100:]) <= 1e-12) and offset_m[-1] < offset_m[100]  # ...and it returns
    free_slide_m = np.linalg.norm(np.diff(filt[:60] + feet[:60, 0], axis=0), axis=1)
    assert free_slide_m.max() > 5 * slide_m  # the jitter a lock takes out


def test_a_wrong_pose_below_the_floor_raises_the_root_gradually_not_in_a_jump() -> None:
    """The network's feet suddenly a metre lower (a wrong pose): the floor lifts the root by at most the
    return limit a frame, so a wrong pose cannot throw the root up; a falling root is still stopped at once
    (test_bad_imu_input_in_a_long_dropout_is_no_free_fall)."""
    settings = TrackerSettings()
    tracker = RootTracker(settings)
    tracker.set_floor(UP_CAMERA, FLOOR_M)
    tracker.reset(np.array([0.0, 0.1, 3.0]), np.zeros(3))
    feet_low = FEET_REL_M + np.array([0.0, 1.0, 0.0])  # camera y is down: 1 m below the floor
    heights = []
    for _ in range(90):
        pos = tracker.update(np.zeros(3), np.zeros(3), np.zeros(3), 0.0, np.zeros(2), DT_S, None, feet_low)
        heights.append(float(UP_CAMERA @ pos))
    steps = np.diff([UP_CAMERA @ np.array([0.0, 0.1, 3.0])] + heights)
    assert steps.max() <= settings.return_max_correction_mps * DT_S + 1e-9
    assert heights[-1] - heights[0] > 0.5  # it does rise toward putting the feet on the floor
