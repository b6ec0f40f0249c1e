"""The one interface every stereo camera source implements, its calibration, and `open_camera(url)`.

URL schemes (one module each, imported when used, like the pods' `open_pod`):
  oakd://[MXID][?fps=60&size=1280x800]      Luxonis OAK-D mono pair via depthai     -> depthai_source
  uvc://INDEX?calib=FILE[&fps=60&size=WxH]  side-by-side UVC camera via OpenCV       -> uvc
  uvc:///path/video.mp4?calib=FILE[&realtime=1]  a side-by-side video file           -> uvc
  replay://DIR[?realtime=1]                 recorded frames (PNGs + calibration)     -> replay
FILE is a StereoCalibration JSON (`sipose camera calibrate` writes one). Without `realtime=1` a file
source delivers frames as fast as they are read; with it, at the pace they were recorded.

Frame convention (the one edge.perception.lifting assumes): every frame a source returns is RECTIFIED,
both images share `StereoCalibration.intrinsics`, and the right camera is the left one moved by
+`baseline_m` along x. The 3D frame is the rectified left camera's, which differs from the physical
left camera by the rectification rotation (R1, usually well under a degree).

Blocking semantics: `read(timeout_s)` waits at most `timeout_s` and returns None when no frame came in
time; a finite source (a file, a recording) that has run out also returns None and sets `ended`.
Live sources keep at most a couple of frames: when the consumer falls behind, the oldest are dropped and
counted in `dropped` (DESIGN.md "Layout": frames are never queued without bound).
"""

from __future__ import annotations

import abc
import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from edge.body.keypoints import N_KEYPOINTS
from edge.errors import SiposeError
from edge.synth.stereo import StereoRig


class CameraError(SiposeError):
    """Root of the camera errors: a bad URL or setting, a camera that failed, a frame that does not fit."""


class CameraNotFound(CameraError):
    """No camera answers at the URL (no device attached, wrong id or index, missing file)."""


class CalibrationError(CameraError):
    """A calibration that cannot be used or made: a malformed file, too few boards, a non-horizontal pair."""


SCHEMES = ("oakd", "uvc", "replay")
DEFAULT_DEPTH_RANGE_M = (0.3, 15.0)
"""Accepted depths when a calibration names none: as the OAK-D preset (edge.synth.stereo.OAK_D)."""
CALIBRATION_FORMAT = "sipose-stereo-calibration"
CALIBRATION_VERSION = 1


def _matrix(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """`value` as a read-only finite float64 array of `shape`; CalibrationError names the field otherwise."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(
            f"{name} must be a numeric array of shape {shape}, got {value!r:.80}"
        ) from None
    if array.shape != shape or not np.all(np.isfinite(array)):
        raise CalibrationError(f"{name} must be a finite array of shape {shape}, got shape {array.shape}")
    array.setflags(write=False)
    return array


def _distortion(name: str, value: Any) -> np.ndarray:
    array = np.array(value, dtype=np.float64).reshape(-1)
    if array.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(array)):
        raise CalibrationError(
            f"{name} must hold 4, 5, 8, 12 or 14 finite OpenCV distortion coefficients, got {array.size}"
        )
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class RawStereo:
    """The physical (unrectified) pair and the rectification that maps it onto the rectified pair.

    OpenCV names: intrinsics_l/r = cameraMatrix1/2, distortion_l/r = distCoeffs1/2,
    rot_right_from_left, t_right_from_left_m = stereoCalibrate's R, T (p_right = R p_left + T, so T is
    about (-baseline, 0, 0)), rot_rect_from_raw_l/r = stereoRectify's R1/R2, proj_l/r = P1/P2.
    """

    intrinsics_l: np.ndarray  # (3, 3) px
    distortion_l: np.ndarray  # (n,) OpenCV order k1, k2, p1, p2[, k3, ...]
    intrinsics_r: np.ndarray  # (3, 3) px
    distortion_r: np.ndarray  # (n,)
    rot_right_from_left: np.ndarray  # (3, 3)
    t_right_from_left_m: np.ndarray  # (3,)
    rot_rect_from_raw_l: np.ndarray  # (3, 3) R1
    rot_rect_from_raw_r: np.ndarray  # (3, 3) R2
    proj_l: np.ndarray  # (3, 4) P1, px
    proj_r: np.ndarray  # (3, 4) P2, px

    def __post_init__(self) -> None:
        shapes = {
            "intrinsics_l": (3, 3),
            "intrinsics_r": (3, 3),
            "rot_right_from_left": (3, 3),
            "t_right_from_left_m": (3,),
            "rot_rect_from_raw_l": (3, 3),
            "rot_rect_from_raw_r": (3, 3),
            "proj_l": (3, 4),
            "proj_r": (3, 4),
        }
        for name, shape in shapes.items():
            object.__setattr__(self, name, _matrix(f"raw.{name}", getattr(self, name), shape))
        for name in ("distortion_l", "distortion_r"):
            object.__setattr__(self, name, _distortion(f"raw.{name}", getattr(self, name)))

    def to_json(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name).tolist() for f in fields(self)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> RawStereo:
        names = {f.name for f in fields(cls)}
        _check_keys("raw", data, names, names)
        return cls(**{name: data[name] for name in names})


@dataclass(frozen=True, eq=False)
class StereoCalibration:
    """A rectified stereo pair: the shared intrinsics K and baseline that lifting needs, the image size,
    the accepted depths, and (when the pair was calibrated rather than born rectified) the raw pair."""

    intrinsics: np.ndarray  # (3, 3) px, shared by both rectified images
    baseline_m: float  # the right camera's offset along +x of the rectified left camera
    width_px: int  # of one (rectified) image
    height_px: int
    depth_range_m: tuple[float, float] = DEFAULT_DEPTH_RANGE_M
    raw: RawStereo | None = None  # None: the frames arrive rectified, nothing to undo
    name: str = "camera"
    rms_px: float | None = None  # stereo reprojection error of the calibration that made it, if known
    extra: dict[str, Any] = field(default_factory=dict)  # provenance (device id, board), kept in the JSON

    def __post_init__(self) -> None:
        k = _matrix("intrinsics", self.intrinsics, (3, 3))
        if not (k[0, 0] > 0 and k[1, 1] > 0):
            raise CalibrationError(f"intrinsics fx, fy must be > 0 px, got {k[0, 0]}, {k[1, 1]}")
        object.__setattr__(self, "intrinsics", k)
        if not (np.isfinite(self.baseline_m) and self.baseline_m > 0):
            raise CalibrationError(f"baseline_m must be a positive length in metres, got {self.baseline_m}")
        object.__setattr__(self, "baseline_m", float(self.baseline_m))
        if not (int(self.width_px) > 0 and int(self.height_px) > 0):
            raise CalibrationError(f"image size must be > 0, got {self.width_px}x{self.height_px}")
        object.__setattr__(self, "width_px", int(self.width_px))
        object.__setattr__(self, "height_px", int(self.height_px))
        z_min, z_max = (float(v) for v in self.depth_range_m)
        if not (0 < z_min < z_max):
            raise CalibrationError(f"depth_range_m must be 0 < min < max metres, got {self.depth_range_m}")
        object.__setattr__(self, "depth_range_m", (z_min, z_max))

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of one image, the order OpenCV takes sizes in."""
        return (self.width_px, self.height_px)

    def rig(self, fps: float = 60.0) -> StereoRig:
        """The same pair as an edge.synth.stereo.StereoRig (what synthesis and the evaluation take)."""
        k = self.intrinsics
        return StereoRig(
            name=self.name, fx_px=float(k[0, 0]), fy_px=float(k[1, 1]), cx_px=float(k[0, 2]),
            cy_px=float(k[1, 2]), baseline_m=self.baseline_m, width_px=self.width_px,
            height_px=self.height_px, depth_range_m=self.depth_range_m, fps=fps,
        )  # fmt: skip

    @classmethod
    def from_rig(cls, rig: StereoRig) -> StereoCalibration:
        """An ideal, born-rectified calibration from a rig preset (no raw pair)."""
        return cls(
            rig.intrinsics(), rig.baseline_m, rig.width_px, rig.height_px, rig.depth_range_m, name=rig.name
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "format": CALIBRATION_FORMAT,
            "version": CALIBRATION_VERSION,
            "name": self.name,
            "intrinsics": self.intrinsics.tolist(),
            "baseline_m": self.baseline_m,
            "width_px": self.width_px,
            "height_px": self.height_px,
            "depth_range_m": list(self.depth_range_m),
            "rms_px": self.rms_px,
            "raw": None if self.raw is None else self.raw.to_json(),
            "extra": dict(self.extra),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> StereoCalibration:
        """The inverse of `to_json`; CalibrationError names a missing, unknown or malformed field."""
        if not isinstance(data, Mapping):
            raise CalibrationError(f"a calibration must be a JSON object, got {type(data).__name__}")
        required = {"format", "version", "intrinsics", "baseline_m", "width_px", "height_px"}
        optional = {"name", "depth_range_m", "rms_px", "raw", "extra"}
        _check_keys("calibration", data, required, required | optional)
        if data["format"] != CALIBRATION_FORMAT or data["version"] != CALIBRATION_VERSION:
            raise CalibrationError(
                f"calibration format {data['format']!r} version {data['version']!r} is not "
                f"{CALIBRATION_FORMAT!r} version {CALIBRATION_VERSION}"
            )
        raw = data.get("raw")
        depth_range = data.get("depth_range_m", DEFAULT_DEPTH_RANGE_M)
        if not (isinstance(depth_range, (list, tuple)) and len(depth_range) == 2):
            raise CalibrationError(f"depth_range_m must be [min, max] metres, got {depth_range!r}")
        try:
            return cls(
                intrinsics=data["intrinsics"],
                baseline_m=float(data["baseline_m"]),
                width_px=int(data["width_px"]),
                height_px=int(data["height_px"]),
                depth_range_m=(float(depth_range[0]), float(depth_range[1])),
                raw=None if raw is None else RawStereo.from_json(raw),
                name=str(data.get("name", "camera")),
                rms_px=None if data.get("rms_px") is None else float(data["rms_px"]),
                extra=dict(data.get("extra") or {}),
            )
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"malformed calibration: {exc}") from None

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> StereoCalibration:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise CalibrationError(f"calibration file {path} does not exist") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CalibrationError(f"calibration file {path} is not readable JSON: {exc}") from None
        try:
            return cls.from_json(data)
        except CalibrationError as exc:
            raise CalibrationError(f"calibration file {path}: {exc}") from None

    def describe(self) -> str:
        """A few human lines: what `sipose camera info` prints."""
        k = self.intrinsics
        lines = [
            f"camera: {self.name}",
            f"image: {self.width_px} x {self.height_px} px (each of left, right; rectified)",
            f"intrinsics: fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} cy {k[1, 2]:.2f} px",
            f"baseline: {self.baseline_m * 1000:.2f} mm",
            f"depth range: {self.depth_range_m[0]:g} - {self.depth_range_m[1]:g} m",
            f"1 px of disparity at 2 m: {2.0**2 / (k[0, 0] * self.baseline_m) * 100:.1f} cm of depth",
        ]
        if self.rms_px is not None:
            lines.append(f"calibration RMS reprojection error: {self.rms_px:.3f} px")
        if self.raw is None:
            lines.append("rectification: none (frames arrive rectified)")
        else:
            angle_deg = np.degrees(
                np.arccos(np.clip((np.trace(self.raw.rot_rect_from_raw_l) - 1) / 2, -1, 1))
            )
            lines.append(f"rectification: host remap, left image rotated by {angle_deg:.2f} deg")
        lines.extend(f"{key}: {value}" for key, value in sorted(self.extra.items()))
        return "\n".join(lines)


def _check_keys(what: str, data: Mapping[str, Any], required: set[str], allowed: set[str]) -> None:
    missing = sorted(required - set(data))
    unknown = sorted(set(data) - allowed)
    if missing or unknown:
        raise CalibrationError(f"{what}: missing fields {missing}, unknown fields {unknown}")


def rectify_raw_pair(
    intrinsics_l: np.ndarray,
    distortion_l: np.ndarray,
    intrinsics_r: np.ndarray,
    distortion_r: np.ndarray,
    rot_right_from_left: np.ndarray,
    t_right_from_left_m: np.ndarray,
    size_px: tuple[int, int],
    depth_range_m: tuple[float, float] = DEFAULT_DEPTH_RANGE_M,
    alpha: float = 0.0,
    name: str = "camera",
    rms_px: float | None = None,
    extra: Mapping[str, Any] | None = None,
) -> StereoCalibration:
    """The rectified calibration of a raw left/right pair (cv2.stereoRectify, zero disparity at infinity).

    alpha 0 keeps only valid pixels (no black borders); 1 keeps every source pixel. Raises
    CalibrationError when the right camera is not to the right of the left one (swapped or vertical pair).
    """
    import cv2

    t = np.asarray(t_right_from_left_m, dtype=np.float64).reshape(3)
    if not (t[0] < 0 and abs(t[0]) > 2.0 * max(abs(t[1]), abs(t[2]))):
        raise CalibrationError(
            f"t_right_from_left_m {t.round(4).tolist()} is not a horizontal left/right pair: the right "
            "camera must sit at +x of the left one, so T (p_right = R p_left + T) must be about (-b, 0, 0); "
            "are left and right swapped?"
        )
    k_l = _matrix("intrinsics_l", intrinsics_l, (3, 3))
    k_r = _matrix("intrinsics_r", intrinsics_r, (3, 3))
    d_l = _distortion("distortion_l", distortion_l)
    d_r = _distortion("distortion_r", distortion_r)
    rot = _matrix("rot_right_from_left", rot_right_from_left, (3, 3))
    r1, r2, p1, p2, _q, _roi_l, _roi_r = cv2.stereoRectify(
        k_l, d_l, k_r, d_r, (int(size_px[0]), int(size_px[1])), rot, t.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha,
    )  # fmt: skip
    fx_px = float(p1[0, 0])
    baseline_m = -float(p2[0, 3]) / float(p2[0, 0])
    raw = RawStereo(k_l, d_l, k_r, d_r, rot, t, r1, r2, p1, p2)
    return StereoCalibration(
        intrinsics=np.array([[fx_px, 0.0, p1[0, 2]], [0.0, p1[1, 1], p1[1, 2]], [0.0, 0.0, 1.0]]),
        baseline_m=baseline_m,
        width_px=int(size_px[0]),
        height_px=int(size_px[1]),
        depth_range_m=depth_range_m,
        raw=raw,
        name=name,
        rms_px=rms_px,
        extra=dict(extra or {}),
    )


class Rectifier:
    """Maps raw left/right images onto the rectified pair of a calibration (identity when it has no raw
    pair). The remap tables are built once; `rectify` costs one cv2.remap per image."""

    def __init__(self, calibration: StereoCalibration) -> None:
        self.calibration = calibration
        self._maps: list[tuple[np.ndarray, np.ndarray]] | None = None
        raw = calibration.raw
        if raw is not None:
            import cv2

            self._maps = [
                cv2.initUndistortRectifyMap(k, d, r, p, calibration.size_px, cv2.CV_16SC2)
                for k, d, r, p in (
                    (raw.intrinsics_l, raw.distortion_l, raw.rot_rect_from_raw_l, raw.proj_l),
                    (raw.intrinsics_r, raw.distortion_r, raw.rot_rect_from_raw_r, raw.proj_r),
                )
            ]

    @property
    def is_identity(self) -> bool:
        return self._maps is None

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) rectified; CameraError when an image is not uint8 of the calibrated size."""
        expected = (self.calibration.height_px, self.calibration.width_px)
        for side, image in (("left", left), ("right", right)):
            if image.dtype != np.uint8 or image.shape[:2] != expected or image.ndim not in (2, 3):
                raise CameraError(
                    f"{side} image is {image.dtype} {image.shape}, expected uint8 "
                    f"{expected[0]}x{expected[1]} (grey or 3-channel) as calibrated"
                )
        if self._maps is None:
            return left, right
        import cv2

        out = [
            cv2.remap(image, m1, m2, cv2.INTER_LINEAR)
            for image, (m1, m2) in zip((left, right), self._maps, strict=True)
        ]
        return out[0], out[1]


@dataclass(frozen=True, eq=False)
class StereoFrame:
    """One rectified stereo pair. t_host_s: capture time on the host clock (time.monotonic, the clock the
    pods' samples are mapped to); seq: the source's frame counter (gaps are dropped frames)."""

    t_host_s: float
    seq: int
    left: np.ndarray  # (H, W) or (H, W, 3) uint8
    right: np.ndarray  # same shape as left


@dataclass(frozen=True, eq=False)
class StereoKeypoints:
    """The 2D detections of one stereo pair, COCO-17, in rectified pixels; confidence 0 = not found."""

    t_host_s: float
    xy_l_px: np.ndarray  # (17, 2)
    conf_l: np.ndarray  # (17,)
    xy_r_px: np.ndarray  # (17, 2)
    conf_r: np.ndarray  # (17,)

    def __post_init__(self) -> None:
        for name, shape in (("xy_l_px", (N_KEYPOINTS, 2)), ("conf_l", (N_KEYPOINTS,))):
            for side_name in (name, name.replace("_l", "_r")):
                value = np.asarray(getattr(self, side_name), dtype=np.float64)
                if value.shape != shape:
                    raise CameraError(
                        f"StereoKeypoints.{side_name} must have shape {shape}, got {value.shape}"
                    )
                object.__setattr__(self, side_name, value)


class CameraSource(abc.ABC):
    """A stereo camera delivering rectified `StereoFrame`s (see the module header for the semantics).

    Subclasses implement `_read` and `_close`; this base keeps the counters and the closed state.
    """

    url: str

    def __init__(self, url: str, calibration: StereoCalibration) -> None:
        self.url = url
        self._calibration = calibration
        self._frames = 0
        self._dropped = 0
        self._ended = False
        self._closed = False

    @property
    def calibration(self) -> StereoCalibration:
        return self._calibration

    @property
    def frames(self) -> int:
        """Frames delivered by `read`."""
        return self._frames

    @property
    def dropped(self) -> int:
        """Frames lost before delivery: sequence gaps, overflow of the small buffer, unreadable frames."""
        return self._dropped

    @property
    def ended(self) -> bool:
        """True once a finite source has delivered its last frame (a live camera never ends)."""
        return self._ended

    def read(self, timeout_s: float) -> StereoFrame | None:
        """The next frame, or None when none came within `timeout_s` (or the source has ended)."""
        if self._closed:
            raise CameraError(f"camera {self.url} is closed")
        if self._ended:
            return None
        frame = self._read(max(0.0, float(timeout_s)))
        if frame is not None:
            self._frames += 1
        return frame

    def __iter__(self) -> Iterator[StereoFrame]:
        """Every frame until the source ends (forever for a live camera)."""
        while not self._ended:
            frame = self.read(1.0)
            if frame is not None:
                yield frame

    def close(self) -> None:
        """Release the camera; idempotent."""
        if not self._closed:
            self._closed = True
            self._close()

    @abc.abstractmethod
    def _read(self, timeout_s: float) -> StereoFrame | None: ...

    def _close(self) -> None:
        return None

    def __enter__(self) -> CameraSource:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.url!r}, frames={self._frames}, dropped={self._dropped})"


_QUERY_KEYS = {"oakd": {"fps", "size"}, "uvc": {"calib", "fps", "size", "realtime"}, "replay": {"realtime"}}


@dataclass(frozen=True)
class CameraConfig:
    """A camera URL, parsed and checked once (`from_url`); `open_camera` takes either."""

    scheme: str  # one of SCHEMES
    target: str  # oakd: MXID or ""; uvc: a device index or a file path; replay: a folder
    calib_path: Path | None = None
    fps: float | None = None  # requested capture rate (live cameras); None: the backend's default
    size_px: tuple[int, int] | None = None  # requested capture size (W, H); uvc: of the side-by-side frame
    realtime: bool = False  # file sources: deliver at the recorded pace

    @property
    def url(self) -> str:
        query = []
        if self.calib_path is not None:
            query.append(f"calib={self.calib_path}")
        if self.fps is not None:
            query.append(f"fps={self.fps:g}")
        if self.size_px is not None:
            query.append(f"size={self.size_px[0]}x{self.size_px[1]}")
        if self.realtime:
            query.append("realtime=1")
        return f"{self.scheme}://{self.target}" + ("?" + "&".join(query) if query else "")

    @classmethod
    def from_url(cls, url: str) -> CameraConfig:
        scheme, sep, rest = url.partition("://")
        if not sep or scheme not in SCHEMES:
            raise CameraError(
                f"camera URL {url!r} must start with one of {', '.join(s + '://' for s in SCHEMES)}"
            )
        target, _, query = rest.partition("?")
        options: dict[str, str] = {}
        for item in filter(None, query.split("&")):
            key, eq, value = item.partition("=")
            if not eq or key not in _QUERY_KEYS[scheme]:
                raise CameraError(
                    f"camera URL {url!r}: option {item!r} is not one of {sorted(_QUERY_KEYS[scheme])} "
                    "(key=value)"
                )
            options[key] = value
        if scheme != "oakd" and not target:
            raise CameraError(
                f"camera URL {url!r} names no {'device or file' if scheme == 'uvc' else 'folder'}"
            )
        try:
            fps = float(options["fps"]) if "fps" in options else None
            size_px = None
            if "size" in options:
                w, _, h = options["size"].partition("x")
                size_px = (int(w), int(h))
        except ValueError:
            raise CameraError(f"camera URL {url!r}: fps must be a number and size WxH pixels") from None
        if (fps is not None and not fps > 0) or (size_px is not None and min(size_px) <= 0):
            raise CameraError(f"camera URL {url!r}: fps and size must be positive")
        realtime = options.get("realtime", "0")
        if realtime not in ("0", "1"):
            raise CameraError(f"camera URL {url!r}: realtime must be 0 or 1, got {realtime!r}")
        calib = options.get("calib")
        return cls(scheme, target, Path(calib) if calib else None, fps, size_px, realtime == "1")


def open_camera(url_or_config: str | CameraConfig) -> CameraSource:
    """Open the camera at a URL (see the module header), choosing the backend by scheme."""
    config = (
        url_or_config if isinstance(url_or_config, CameraConfig) else CameraConfig.from_url(url_or_config)
    )
    if config.scheme == "oakd":
        from edge.camera import depthai_source

        return depthai_source.open_oakd(config)
    if config.scheme == "uvc":
        from edge.camera import uvc

        return uvc.open_uvc(config)
    from edge.camera import replay

    return replay.open_replay(config)
