"""The lower-envelope clock fit on synthetic pods: 100 ppm drift, heavy positive jitter, bursts, reboots."""

from __future__ import annotations

import numpy as np
import pytest

from edge.pods.clock import ClockFit, ClockFitSettings

RATE_HZ = 200.0
DRIFT_PPM = 100.0  # the pod's crystal runs fast


def synthetic_pod(
    seconds: float, seed: int, t_host_start_s: float = 5000.0, t_pod_start_us: int = 1_234_567
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_pod_us, t_receive_s, t_sample_true_s): true sample times on the host clock, arrivals only later."""
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE_HZ)
    t_true_s = t_host_start_s + np.arange(n) / RATE_HZ
    t_pod_us = np.round(t_pod_start_us + (t_true_s - t_host_start_s) * (1 + DRIFT_PPM * 1e-6) * 1e6)
    # USB polling + scheduler: a floor plus an exponential tail, and now and then a burst of 2-30 ms
    # (a stalled reader) lasting up to half a second.
    delay_s = 80e-6 + rng.exponential(500e-6, n)
    for start in rng.integers(0, n, int(seconds / 2)):
        delay_s[start : start + rng.integers(10, 100)] += rng.uniform(0.002, 0.030)
    return t_pod_us.astype(np.int64), t_true_s + delay_s, t_true_s


def run_fit(fit: ClockFit, t_pod_us: np.ndarray, t_receive_s: np.ndarray) -> np.ndarray:
    """Causal use, as the manager does: update, then map the same sample."""
    out = np.empty(len(t_pod_us))
    for i, (t_pod, t_rx) in enumerate(zip(t_pod_us.tolist(), t_receive_s.tolist(), strict=True)):
        fit.update(t_pod, t_rx)
        out[i] = fit.host_time_s(t_pod)
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_error_under_0p2_ms_after_warm_up_with_drift_jitter_and_bursts(seed: int) -> None:
    t_pod_us, t_receive_s, t_true_s = synthetic_pod(60.0, seed)
    fit = ClockFit()
    t_fit_s = run_fit(fit, t_pod_us, t_receive_s)
    warm = t_true_s - t_true_s[0] >= 2.0
    error_s = t_fit_s[warm] - t_true_s[warm]
    assert np.max(np.abs(error_s)) < 0.2e-3, f"max error {np.max(np.abs(error_s)) * 1e3:.3f} ms"
    # The fitted rate matches the pod's: slope host/pod = 1 / (1 + 100 ppm).
    assert fit.drift_ppm == pytest.approx(-DRIFT_PPM, abs=5.0)
    assert fit.reset_count == 0
    assert fit.is_warm


def test_fit_ignores_a_long_burst_of_delay() -> None:
    t_pod_us, t_receive_s, t_true_s = synthetic_pod(30.0, seed=7)
    t_receive_s = t_receive_s.copy()
    t_receive_s[3000:3600] += 0.5  # three seconds of everything half a second late
    t_fit_s = run_fit(ClockFit(), t_pod_us, t_receive_s)
    error_s = np.abs(t_fit_s - t_true_s)[400:]
    assert np.max(error_s) < 0.2e-3


def test_pod_reboot_restarts_the_fit() -> None:
    t_pod_a, rx_a, true_a = synthetic_pod(10.0, seed=4, t_host_start_s=100.0, t_pod_start_us=5_000_000)
    # The pod reboots: its clock starts again near zero, half a second of host time later.
    t_pod_b, rx_b, true_b = synthetic_pod(10.0, seed=5, t_host_start_s=110.5, t_pod_start_us=200_000)
    fit = ClockFit()
    run_fit(fit, t_pod_a, rx_a)
    t_fit_b = run_fit(fit, t_pod_b, rx_b)
    assert fit.reset_count == 1
    warm = true_b - true_b[0] >= 2.0
    assert np.max(np.abs(t_fit_b[warm] - true_b[warm])) < 0.2e-3


def test_clock_jump_forward_restarts_the_fit() -> None:
    t_pod_us, rx_s, true_s = synthetic_pod(20.0, seed=6)
    t_pod_us = t_pod_us.copy()
    t_pod_us[2000:] += 3_000_000  # the pod's clock leaps 3 s ahead (a firmware fault, a swapped pod)
    fit = ClockFit()
    t_fit_s = run_fit(fit, t_pod_us, rx_s)
    assert fit.reset_count == 1
    assert np.max(np.abs(t_fit_s[2400:] - true_s[2400:])) < 0.2e-3


def test_first_seconds_are_offset_only_and_bounded() -> None:
    t_pod_us, rx_s, true_s = synthetic_pod(2.0, seed=8)
    fit = ClockFit()
    t_fit_s = run_fit(fit, t_pod_us, rx_s)
    # Even before the drift is fitted, the line is never far from the truth after the first few samples.
    assert np.max(np.abs(t_fit_s[20:] - true_s[20:])) < 1e-3


def test_pod_time_us_inverts_host_time_s() -> None:
    t_pod_us, rx_s, _ = synthetic_pod(5.0, seed=9)
    fit = ClockFit()
    run_fit(fit, t_pod_us, rx_s)
    t_host_s = fit.host_time_s(int(t_pod_us[500]))
    assert fit.pod_time_us(t_host_s) == pytest.approx(t_pod_us[500], abs=0.01)


def test_use_before_any_point_raises() -> None:
    with pytest.raises(ValueError, match="before any update"):
        ClockFit().host_time_s(0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"window_s": 0.0},
        {"bin_s": 10.0},
        {"min_fit_span_s": 30.0},
        {"max_drift_ppm": -1.0},
        {"reset_below_line_s": 0},
    ],
)
def test_settings_reject_bad_values(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        ClockFitSettings(**kwargs)
