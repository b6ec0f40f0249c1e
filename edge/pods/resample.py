"""Resampling one pod's samples to requested host timestamps (e.g. camera frame times).

Pure functions over arrays. Orientation is interpolated by slerp along the shortest path (q and -q
are the same rotation), acceleration and angular rate linearly. A requested time before the first
sample, after the last, or inside a gap longer than `max_gap_s` is not extrapolated: its values are
NaN and its `valid` entry is False, so a consumer has to decide what to do about it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_MAX_GAP_S = 0.05
"""Ten samples at 200 Hz: a longer hole is a dropout, not something to interpolate across."""


@dataclass(frozen=True)
class PodSeries:
    """One pod's samples in host time, oldest first (N samples)."""

    t_host_s: np.ndarray  # (N,) strictly increasing
    quat_world_from_sensor: np.ndarray  # (N, 4) w, x, y, z
    acc_world_mps2: np.ndarray  # (N, 3)
    gyr_sensor_rps: np.ndarray  # (N, 3)

    def __post_init__(self) -> None:
        n = self.t_host_s.shape[0]
        for name, width in (("quat_world_from_sensor", 4), ("acc_world_mps2", 3), ("gyr_sensor_rps", 3)):
            shape = getattr(self, name).shape
            if shape != (n, width):
                raise ValueError(f"PodSeries.{name} has shape {shape}, expected ({n}, {width})")
        if n > 1 and not np.all(np.diff(self.t_host_s) > 0):
            raise ValueError("PodSeries.t_host_s must be strictly increasing")


@dataclass(frozen=True)
class Resampled:
    """Values at the requested times (M of them); rows where `valid` is False are NaN."""

    t_host_s: np.ndarray  # (M,)
    quat_world_from_sensor: np.ndarray  # (M, 4) w, x, y, z
    acc_world_mps2: np.ndarray  # (M, 3)
    gyr_sensor_rps: np.ndarray  # (M, 3)
    valid: np.ndarray  # (M,) bool


def slerp_wxyz(q0: np.ndarray, q1: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """Shortest-path spherical interpolation of unit quaternions (K, 4) wxyz at `fraction` (K,) in [0, 1]."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64).copy()
    u = np.asarray(fraction, dtype=np.float64)[:, None]
    dot = np.sum(q0 * q1, axis=1)
    q1[dot < 0] *= -1.0  # the other hemisphere is the same rotation; go the short way
    dot = np.clip(np.abs(dot), -1.0, 1.0)[:, None]
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    # Near-identical quaternions: sin(theta) -> 0, where the linear blend is exact to first order.
    near = sin_theta[:, 0] < 1e-6
    safe_sin = np.where(near[:, None], 1.0, sin_theta)
    w0 = np.where(near[:, None], 1.0 - u, np.sin((1.0 - u) * theta) / safe_sin)
    w1 = np.where(near[:, None], u, np.sin(u * theta) / safe_sin)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def resample(series: PodSeries, t_query_s: np.ndarray, max_gap_s: float = DEFAULT_MAX_GAP_S) -> Resampled:
    """Interpolate `series` at the host times `t_query_s` (M,), marking what cannot be interpolated."""
    t_query_s = np.asarray(t_query_s, dtype=np.float64).reshape(-1)
    m = t_query_s.shape[0]
    quat = np.full((m, 4), np.nan)
    acc = np.full((m, 3), np.nan)
    gyr = np.full((m, 3), np.nan)
    valid = np.zeros(m, dtype=bool)
    t = series.t_host_s
    n = t.shape[0]
    if n == 0 or m == 0:
        return Resampled(t_query_s, quat, acc, gyr, valid)
    # Index of the sample at or after each query; an exact hit on the first sample is allowed.
    after = np.searchsorted(t, t_query_s, side="left")
    inside = (t_query_s >= t[0]) & (t_query_s <= t[-1])
    hi = np.clip(after, 1, n - 1) if n > 1 else np.zeros(m, dtype=np.intp)
    lo = np.maximum(hi - 1, 0)
    if n == 1:
        valid = inside  # a single sample answers only its own exact time
        quat[valid], acc[valid], gyr[valid] = (
            series.quat_world_from_sensor[0],
            series.acc_world_mps2[0],
            series.gyr_sensor_rps[0],
        )
        return Resampled(t_query_s, quat, acc, gyr, valid)
    span_s = t[hi] - t[lo]
    valid = inside & (span_s <= max_gap_s)
    if not np.any(valid):
        return Resampled(t_query_s, quat, acc, gyr, valid)
    lo_v, hi_v = lo[valid], hi[valid]
    quat[valid], acc[valid], gyr[valid] = interpolate(
        t[lo_v], t[hi_v], series.quat_world_from_sensor[lo_v], series.quat_world_from_sensor[hi_v],
        series.acc_world_mps2[lo_v], series.acc_world_mps2[hi_v], series.gyr_sensor_rps[lo_v],
        series.gyr_sensor_rps[hi_v], t_query_s[valid],
    )  # fmt: skip
    return Resampled(t_query_s, quat, acc, gyr, valid)


def interpolate(
    t_lo_s: np.ndarray,
    t_hi_s: np.ndarray,
    quat_lo: np.ndarray,
    quat_hi: np.ndarray,
    acc_lo: np.ndarray,
    acc_hi: np.ndarray,
    gyr_lo: np.ndarray,
    gyr_hi: np.ndarray,
    t_query_s: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Between K bracketing sample pairs (t_lo < t_query <= t_hi), at t_query (K,): (quat (K, 4) by slerp,
    acc (K, 3), gyr (K, 3) linearly). The pairs may come from different pods (PodManager.tick does all
    of a tick's pods in one call)."""
    u = (t_query_s - t_lo_s) / (t_hi_s - t_lo_s)
    quat = slerp_wxyz(quat_lo, quat_hi, u)
    acc = acc_lo + (acc_hi - acc_lo) * u[:, None]
    gyr = gyr_lo + (gyr_hi - gyr_lo) * u[:, None]
    return quat, acc, gyr
