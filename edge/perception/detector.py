"""The pluggable 2D keypoint detector stage: one image in, COCO-17 keypoints in pixels out.

Everything after this stage (stereo lifting, the geometric IK, the fusion network) sees only `Keypoints2D`, so
it never depends on which detector produced them (DESIGN.md, "Camera and keypoints").

Conventions of `Keypoints2D`:
- COCO-17 order (`edge.body.skeleton.COCO17_NAMES`); "left" is the person's left.
- `xy_px` are OpenCV pixel coordinates of the image given to `detect`: x right, y down, the centre of the
  top-left pixel at (0, 0), the same convention as the principal point of K.
- `conf` in [0, 1]; 0 means "not found", and then `xy_px` is 0 too (finite, like the lifting's outputs),
  so consumers mask by conf > 0.

Detectors register a factory under a name (`register_detector`) and are built by `make_detector(name,
**options)`. A detector may keep tracking state; `detect(image, view=...)` keeps one state per camera
view, so the left and right images of a stereo pair each track their own person.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from edge.body.skeleton import COCO17_NAMES
from edge.errors import SiposeError

N_COCO17 = len(COCO17_NAMES)


class DetectorError(SiposeError):
    """A detector cannot be built or was given something that is not an image."""


# BlazePose's 33 landmarks (MediaPipe pose_landmark topology: 0 nose, 2 left eye, 5 right eye, 7 left ear,
# 8 right ear, 11/12 shoulders, 13/14 elbows, 15/16 wrists, 23/24 hips, 25/26 knees, 27/28 ankles, each
# pair left then right, the person's left as in COCO) -> COCO-17, in COCO order. Defined once, here.
BLAZEPOSE33_TO_COCO17: tuple[int, ...] = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
N_BLAZEPOSE = 33


@dataclass(frozen=True)
class Keypoints2D:
    """One image's COCO-17 keypoints: xy_px (17, 2) float64 pixels, conf (17,) float64 in [0, 1]."""

    xy_px: np.ndarray
    conf: np.ndarray

    def __post_init__(self) -> None:
        xy_px = np.array(self.xy_px, dtype=np.float64)
        conf = np.array(self.conf, dtype=np.float64)
        if xy_px.shape != (N_COCO17, 2) or conf.shape != (N_COCO17,):
            raise DetectorError(
                f"Keypoints2D needs xy_px ({N_COCO17}, 2) and conf ({N_COCO17},), "
                f"got {xy_px.shape} and {conf.shape}"
            )
        if not (np.all(np.isfinite(xy_px)) and np.all(np.isfinite(conf))):
            raise DetectorError("Keypoints2D xy_px and conf must be finite (use conf 0 for a missing point)")
        if np.any(conf < 0.0) or np.any(conf > 1.0):
            raise DetectorError(f"Keypoints2D conf must lie in [0, 1], got [{conf.min()}, {conf.max()}]")
        xy_px[conf == 0.0] = 0.0
        xy_px.setflags(write=False)
        conf.setflags(write=False)
        object.__setattr__(self, "xy_px", xy_px)
        object.__setattr__(self, "conf", conf)

    @classmethod
    def empty(cls) -> Keypoints2D:
        """No person found: every confidence 0."""
        return cls(np.zeros((N_COCO17, 2)), np.zeros(N_COCO17))

    @classmethod
    def from_blazepose33(cls, xy_px: np.ndarray, conf: np.ndarray) -> Keypoints2D:
        """Pick the COCO-17 points out of BlazePose's 33 landmarks (xy_px (33, 2), conf (33,))."""
        xy_px = np.asarray(xy_px, dtype=np.float64)
        conf = np.asarray(conf, dtype=np.float64)
        if xy_px.shape != (N_BLAZEPOSE, 2) or conf.shape != (N_BLAZEPOSE,):
            raise DetectorError(
                f"BlazePose landmarks must be xy_px ({N_BLAZEPOSE}, 2) and conf ({N_BLAZEPOSE},), "
                f"got {xy_px.shape} and {conf.shape}"
            )
        index = list(BLAZEPOSE33_TO_COCO17)
        return cls(xy_px[index], conf[index])

    @property
    def found(self) -> np.ndarray:
        """(17,) bool: the points with conf > 0."""
        return self.conf > 0.0


@runtime_checkable
class KeypointDetector(Protocol):
    """A 2D keypoint detector. `detect` takes a uint8 image, (H, W) gray or (H, W, 3) BGR (OpenCV's order),
    and never raises for an image without a person (it returns `Keypoints2D.empty()`)."""

    name: str

    def detect(self, image: np.ndarray, *, view: int = 0) -> Keypoints2D:
        """Keypoints of the most prominent person; `view` names the camera stream for tracking state."""
        ...

    def close(self) -> None:
        """Release the model; the detector is unusable afterwards."""
        ...


def check_image(image: np.ndarray) -> np.ndarray:
    """The image as a (H, W, 3) uint8 RGB array, or a DetectorError naming what is wrong with it."""
    import cv2

    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        kind = image.dtype if isinstance(image, np.ndarray) else type(image).__name__
        raise DetectorError(f"detect needs a uint8 numpy image, got {kind}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise DetectorError(f"detect needs a (H, W) gray or (H, W, 3) BGR image, got shape {image.shape}")
    if image.shape[0] < 2 or image.shape[1] < 2:
        raise DetectorError(f"detect needs an image of at least 2 x 2 pixels, got {image.shape}")
    code = cv2.COLOR_GRAY2RGB if image.ndim == 2 else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(np.ascontiguousarray(image), code)


DetectorFactory = Callable[..., KeypointDetector]

# name -> factory, or name -> "module:attribute" for built-ins imported on first use (so importing this
# module never loads a runtime such as LiteRT).
_REGISTRY: dict[str, DetectorFactory | str] = {
    "blazepose": "edge.perception.blazepose:BlazePoseDetector",
}


def register_detector(name: str, factory: DetectorFactory) -> None:
    """Make `make_detector(name, **options)` call `factory(**options)`."""
    if not name or name in _REGISTRY:
        raise DetectorError(f"detector name {name!r} is empty or already registered")
    _REGISTRY[name] = factory


def detector_names() -> tuple[str, ...]:
    """The registered detector names, sorted."""
    return tuple(sorted(_REGISTRY))


def make_detector(name: str, **options: object) -> KeypointDetector:
    """Build the detector registered as `name` with its options (e.g. num_threads=2)."""
    entry = _REGISTRY.get(name)
    if entry is None:
        raise DetectorError(f"unknown detector {name!r}; known: {', '.join(detector_names())}")
    if isinstance(entry, str):
        module_name, attribute = entry.split(":")
        entry = getattr(importlib.import_module(module_name), attribute)
    return entry(**options)


def detect_stereo(
    detector: KeypointDetector, left: np.ndarray, right: np.ndarray
) -> tuple[Keypoints2D, Keypoints2D]:
    """Detect on both images of a rectified pair (views 0 and 1, so tracking state stays per camera)."""
    if not (isinstance(left, np.ndarray) and isinstance(right, np.ndarray)) or left.shape != right.shape:
        shapes = [getattr(image, "shape", type(image).__name__) for image in (left, right)]
        raise DetectorError(
            f"a stereo pair needs two images of the same shape, got {shapes[0]} and {shapes[1]}"
        )
    return detector.detect(left, view=0), detector.detect(right, view=1)
