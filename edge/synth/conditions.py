"""The camera conditions of the evaluation (paper Sec. IV) and the camera-dropout segments.

Conditions, as `Condition` values (their `.value` is the name the CLI and reports use):

- `ideal`: the ground-truth keypoints, confidence 1 everywhere (the paper's sigma = 0).
- `noise5`, `noise15`: the paper's "random gaussian noises added to the ground-truth 3D keypoints" with
  sigma = 5 and 15 cm. Exact meaning here: independent N(0, sigma^2) on each of the three camera-frame
  axes of every keypoint in every frame, added to p_C only (the 3D error norm then averages about
  1.6 sigma: 8 cm and 24 cm); p_R stays the truth and the confidence 1, so these conditions isolate the
  metric (translation) error, as in the paper's table.
- `stereo`: the full pixel-level model of a virtual stereo camera (edge.synth.stereo), lifted by the
  runtime's own code (edge.perception.lifting).
- `dropout`: `stereo` plus camera dropout segments (`dropout_segments`) in which every confidence is 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from edge.synth import SynthError


class Condition(str, Enum):
    """How the camera observations of a sequence are synthesised."""

    IDEAL = "ideal"
    NOISE5 = "noise5"
    NOISE15 = "noise15"
    STEREO = "stereo"
    DROPOUT = "dropout"


CONDITION_NAMES: tuple[str, ...] = tuple(c.value for c in Condition)

GAUSSIAN_SIGMA_M: dict[Condition, float] = {Condition.NOISE5: 0.05, Condition.NOISE15: 0.15}
"""Per-axis standard deviation of the noise added to p_C in the Gaussian conditions, metres."""


class UnknownConditionError(SynthError):
    """A condition name that is not one of CONDITION_NAMES."""


def parse_condition(name: str | Condition) -> Condition:
    """The Condition for a name such as "noise5" (a Condition passes through)."""
    if isinstance(name, Condition):
        return name
    try:
        return Condition(name)
    except ValueError:
        raise UnknownConditionError(
            f"unknown camera condition {name!r}, expected one of {', '.join(CONDITION_NAMES)}"
        ) from None


@dataclass(frozen=True)
class DropoutSettings:
    """Camera dropout segments: lengths log-uniform in [min_s, max_s] (most dropouts are short
    occlusions, a few are the subject leaving the view), covering a fraction of the sequence drawn
    uniformly from `fraction_range`."""

    min_s: float = 0.1
    max_s: float = 10.0
    fraction_range: tuple[float, float] = (0.15, 0.25)

    def __post_init__(self) -> None:
        if not (0 < self.min_s <= self.max_s):
            raise SynthError(f"dropout lengths need 0 < min_s <= max_s, got {self.min_s}, {self.max_s} s")
        lo, hi = self.fraction_range
        if not (0 <= lo <= hi < 1):
            raise SynthError(
                f"dropout fraction_range must satisfy 0 <= lo <= hi < 1, got {self.fraction_range}"
            )


def dropout_segments(
    rng: np.random.Generator, n_frames: int, fps: float, settings: DropoutSettings | None = None
) -> np.ndarray:
    """Non-overlapping, non-touching dropout segments (K, 2) as [start, stop) frame indices, sorted.

    Every segment lies wholly inside the sequence and lasts between min_s and max_s. The covered fraction
    is the drawn target up to rounding, except for sequences too short to hold segments of the minimum
    length (then fewer or none).
    """
    settings = settings or DropoutSettings()
    if n_frames < 0 or fps <= 0:
        raise SynthError(f"need n_frames >= 0 and fps > 0, got {n_frames} frames at {fps} fps")
    min_len = max(1, int(np.ceil(settings.min_s * fps - 1e-9)))
    max_len = max(min_len, int(np.floor(settings.max_s * fps + 1e-9)))
    budget = int(round(rng.uniform(*settings.fraction_range) * n_frames))
    lengths: list[int] = []
    while budget - sum(lengths) >= min_len:
        left = budget - sum(lengths)
        length = int(round(np.exp(rng.uniform(np.log(min_len), np.log(max_len)))))
        lengths.append(min(length, left))
    free = n_frames - sum(lengths)
    # Inner gaps need at least one frame so that adjacent segments stay distinguishable.
    while lengths and free < len(lengths) - 1:
        free += lengths.pop()
    if not lengths:
        return np.zeros((0, 2), dtype=np.int64)
    order = rng.permutation(len(lengths))
    lengths_arr = np.array(lengths, dtype=np.int64)[order]
    n_gaps = len(lengths) + 1
    spare = free - (len(lengths) - 1)
    # A uniform random split of the spare frames into n_gaps parts (stars and bars).
    cuts = np.sort(rng.integers(0, spare + 1, size=n_gaps - 1))
    gaps = np.diff(np.concatenate([[0], cuts, [spare]])).astype(np.int64)
    gaps[1:-1] += 1
    starts = np.cumsum(np.concatenate([[gaps[0]], (lengths_arr + gaps[1:])[:-1]]))
    return np.stack([starts, starts + lengths_arr], axis=1)


def segments_to_mask(segments: np.ndarray, n_frames: int) -> np.ndarray:
    """(T,) bool, True inside any [start, stop) segment of `segments` (K, 2)."""
    mask = np.zeros(n_frames, dtype=bool)
    for start, stop in np.asarray(segments, dtype=np.int64).reshape(-1, 2):
        mask[start:stop] = True
    return mask
