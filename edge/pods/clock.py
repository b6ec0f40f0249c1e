"""Per-pod clock fit: host receive time against pod sample time, t_host = offset + (1 + drift) * t_pod.

A pure, stateful estimator with no I/O. Receive delays (USB polling, scheduler, the simulator's jitter)
only ever make a report arrive *later* than its sample, so the best line is the one that runs under
every point of the recent past, touching the earliest arrivals: the lower convex hull of the
(t_pod, t_host) points. Of the hull's edges we take the one that spans the window's centre of mass,
which is the solution of "minimise the mean gap above the line subject to being under all points"
(the classic lower-envelope clock estimator, Moon, Skelly & Towsley 1999). Bursts of delay lift
points above the line and so change nothing; a pod reboot (t_pod jumps back) or a point far below
the line (a clock jump) restarts the fit.

To keep the cost flat at 200 Hz the window is binned: each bin keeps only its lowest point (lowest
against the current slope), and the hull is rebuilt over the bins when a bin gets a new lowest point
or a point arrives under the line. Only the newest bin changes between bins starting (every `bin_s`), so
the hull of the others (and their x sum) is kept and the newest point is pushed onto a copy of it: the
monotone chain is incremental, so that is the same hull, found in a few steps instead of 200.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

US_PER_S = 1_000_000.0


@dataclass(frozen=True)
class ClockFitSettings:
    """How the fit behaves; the defaults suit a 200 Hz pod on USB or the simulator's TCP link."""

    window_s: float = 20.0
    """Length of pod time the line is fitted over (older points are forgotten)."""
    bin_s: float = 0.1
    """Width of the bins that each keep one (the lowest) point."""
    min_fit_span_s: float = 2.0
    """Below this span of pod time the drift is not fitted (held at `prior_drift_ppm`), only the offset."""
    max_drift_ppm: float = 1000.0
    """A fitted drift beyond this is not believed (crystals are tens of ppm); the prior is used instead."""
    prior_drift_ppm: float = 0.0
    """Drift assumed until enough span has been seen."""
    reset_below_line_s: float = 0.005
    """A point this far under the fitted line cannot be a delay: the clock jumped, start over."""

    def __post_init__(self) -> None:
        if not self.window_s > 0 or not self.bin_s > 0 or self.bin_s * 4 > self.window_s:
            raise ValueError(
                f"window_s={self.window_s} must be > 0 and at least 4 bins of bin_s={self.bin_s}"
            )
        if self.min_fit_span_s < 0 or self.min_fit_span_s >= self.window_s:
            raise ValueError(f"min_fit_span_s={self.min_fit_span_s} must be in [0, window_s={self.window_s})")
        if not self.max_drift_ppm > 0 or abs(self.prior_drift_ppm) > self.max_drift_ppm:
            raise ValueError(
                f"max_drift_ppm={self.max_drift_ppm} must be > 0 and >= "
                f"|prior_drift_ppm={self.prior_drift_ppm}|"
            )
        if not self.reset_below_line_s > 0:
            raise ValueError(f"reset_below_line_s={self.reset_below_line_s} must be > 0")


class ClockFit:
    """Maps one pod's `t_pod_us` to host seconds (the clock of `time.monotonic()`)."""

    def __init__(self, settings: ClockFitSettings | None = None) -> None:
        self.settings = settings or ClockFitSettings()
        self.reset_count = 0
        self._clear()

    def _clear(self) -> None:
        # Points are kept relative to the first one so float64 keeps sub-microsecond resolution.
        self._t_pod0_us: int | None = None
        self._t_host0_s = 0.0
        self._last_t_pod_us = 0
        # Each bin: [bin index, x_s (pod seconds since t_pod0), y_s (host seconds since t_host0)].
        self._bins: deque[list[float]] = deque()
        # The lower hull and the x sum of every bin but the newest (None: rebuild at the next refit).
        self._settled: tuple[list[tuple[float, float]], float] | None = None
        self._slope = 1.0 + self.settings.prior_drift_ppm * 1e-6
        self._x_ref_s = 0.0
        self._y_ref_s = 0.0
        self.point_count = 0

    def reset(self) -> None:
        """Forget everything (a pod was replaced or rebooted)."""
        self._clear()

    @property
    def drift_ppm(self) -> float:
        """Pod clock rate error as seen from the host: positive means the host clock runs faster."""
        return (self._slope - 1.0) * 1e6

    @property
    def span_s(self) -> float:
        """Pod time covered by the points currently in the window."""
        if not self._bins:
            return 0.0
        return self._bins[-1][1] - self._bins[0][1]

    @property
    def is_warm(self) -> bool:
        """True once the drift is fitted from at least `min_fit_span_s` of data."""
        return self.span_s >= self.settings.min_fit_span_s

    def update(self, t_pod_us: int, t_host_s: float) -> None:
        """Add one report: the pod's sample time and the host time it was received at."""
        if self._t_pod0_us is not None:
            # A pod clock never runs backwards: a reboot; or the point lies impossibly under the line.
            # (Before the fit is warm a point under the line is just an earlier arrival, e.g. after a
            # backlog drained, and only lowers the line.)
            below_s = self.host_time_s(t_pod_us) - t_host_s
            jumped = self.is_warm and below_s > self.settings.reset_below_line_s
            if t_pod_us < self._last_t_pod_us or jumped:
                self.reset_count += 1
                self._clear()
        if self._t_pod0_us is None:
            self._t_pod0_us = t_pod_us
            self._t_host0_s = t_host_s
        self._last_t_pod_us = t_pod_us
        self.point_count += 1
        x_s = (t_pod_us - self._t_pod0_us) / US_PER_S
        y_s = t_host_s - self._t_host0_s
        if self._insert(x_s, y_s):
            self._refit()

    def _insert(self, x_s: float, y_s: float) -> bool:
        """Put the point in its bin; True when the lower envelope may have changed."""
        index = int(x_s // self.settings.bin_s)
        under_line = y_s < self._y_ref_s + self._slope * (x_s - self._x_ref_s)
        bins = self._bins
        if bins and bins[-1][0] == index:
            last = bins[-1]
            # Lowest against the current slope, so the choice inside a bin does not bias the drift.
            if y_s - self._slope * x_s < last[2] - self._slope * last[1]:
                last[1], last[2] = x_s, y_s
                return True
            return under_line
        bins.append([float(index), x_s, y_s])
        oldest_index = index - round(self.settings.window_s / self.settings.bin_s)
        while bins[0][0] <= oldest_index:
            bins.popleft()
        self._settled = None
        return True

    def _refit(self) -> None:
        if len(self._bins) == 1 or self.span_s < self.settings.min_fit_span_s:
            points = [(b[1], b[2]) for b in self._bins]
            self._fit_offset_only(points, 1.0 + self.settings.prior_drift_ppm * 1e-6)
            return
        if self._settled is None:
            settled = [(b[1], b[2]) for b in list(self._bins)[:-1]]
            self._settled = (_lower_hull(settled), sum(p[0] for p in settled))
        hull_settled, x_sum_settled = self._settled
        newest = (self._bins[-1][1], self._bins[-1][2])
        hull = _lower_hull([newest], hull_settled.copy())
        x_centre_s = (x_sum_settled + newest[0]) / len(self._bins)
        for (x1, y1), (x2, y2) in zip(hull, hull[1:], strict=False):
            if x2 >= x_centre_s:
                slope = (y2 - y1) / (x2 - x1)
                if abs(slope - 1.0) * 1e6 > self.settings.max_drift_ppm:
                    self._fit_offset_only(points, 1.0 + self.settings.prior_drift_ppm * 1e-6)
                else:
                    self._slope, self._x_ref_s, self._y_ref_s = slope, x1, y1
                return

    def _fit_offset_only(self, points: list[tuple[float, float]], slope: float) -> None:
        # The line of the given slope under every point touches the lowest one.
        x_low, y_low = min(points, key=lambda p: p[1] - slope * p[0])
        self._slope, self._x_ref_s, self._y_ref_s = slope, x_low, y_low

    def host_time_s(self, t_pod_us: int) -> float:
        """Host time (s, the `time.monotonic()` clock) at which the pod took a sample stamped `t_pod_us`."""
        if self._t_pod0_us is None:
            raise ValueError("ClockFit.host_time_s called before any update")
        x_s = (t_pod_us - self._t_pod0_us) / US_PER_S
        return self._t_host0_s + self._y_ref_s + self._slope * (x_s - self._x_ref_s)

    def pod_time_us(self, t_host_s: float) -> float:
        """Inverse of `host_time_s`: the pod time (us, fractional) that maps to host time `t_host_s`."""
        if self._t_pod0_us is None:
            raise ValueError("ClockFit.pod_time_us called before any update")
        x_s = self._x_ref_s + (t_host_s - self._t_host0_s - self._y_ref_s) / self._slope
        return self._t_pod0_us + x_s * US_PER_S


def _lower_hull(
    points: list[tuple[float, float]], hull: list[tuple[float, float]] | None = None
) -> list[tuple[float, float]]:
    """Andrew's monotone chain, lower half; `points` are already sorted by x. `hull`: the lower hull of
    points before these (extended in place), so a hull grows a point at a time."""
    hull = [] if hull is None else hull
    for p in points:
        while len(hull) >= 2:
            (ox, oy), (ax, ay) = hull[-2], hull[-1]
            # Pop while the turn o -> a -> p is clockwise or straight (a is not under the chord o-p).
            if (ax - ox) * (p[1] - oy) - (ay - oy) * (p[0] - ox) <= 0:
                hull.pop()
            else:
                break
        hull.append(p)
    return hull
