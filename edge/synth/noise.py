"""Coloured noise shared by the sensor models: the stationary first-order Gauss-Markov process.

The IMU's slow tilt wander (edge.synth.imu) and the keypoint detector's temporally correlated error
(edge.synth.stereo) are the same process, x[t] = phi x[t-1] + sqrt(1 - phi^2) std w[t] with
phi = exp(-1 / (fps tau)), started from its stationary law so that there is no warm-up transient.
"""

from __future__ import annotations

import math

import numpy as np


def gauss_markov(
    rng: np.random.Generator,
    n_frames: int,
    shape: tuple[int, ...],
    std: float,
    time_constant_s: float,
    fps: float,
) -> np.ndarray:
    """Stationary first-order Gauss-Markov (AR(1)) noise (T, *shape) with standard deviation `std` and
    time constant `time_constant_s` (<= 0: white noise) at `fps` frames per second; std 0 draws nothing."""
    from scipy.signal import (
        lfilter,
    )  # here, not at the top: importing scipy.signal takes ~1 s (every CLI start)

    if std == 0:
        return np.zeros((n_frames,) + shape)
    phi = math.exp(-1.0 / (fps * time_constant_s)) if time_constant_s > 0 else 0.0
    drive = rng.standard_normal((n_frames,) + shape) * std * math.sqrt(1.0 - phi * phi)
    start = rng.standard_normal(shape) * std  # drawn from the stationary law, so there is no warm-up
    return lfilter([1.0], [1.0, -phi], drive, axis=0, zi=(phi * start)[None])[0]
