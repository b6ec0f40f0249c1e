"""The demo's bundled motion: a short real mocap clip shipped in the package (edge/data/demo_clip.npz).

`sipose demo` drives its simulated pods and camera from this clip and scores its output against it, so
the demo needs neither ../shared nor a download. The clip is CMU Graphics Lab motion capture (free for
all uses, see ../shared/data/mocap/README.md), subject 02, one of the subjects the shipped model never
trained on (models/train.py VAL_SUBJECTS). It is stored on the body model, as edge.mocap loads it:
local joint rotations as quaternions (float32), the root path, the subject's bone lengths.

Remake it (deterministic) with
    python -m edge.demo_clip --bvh ../shared/data/mocap/cmu_mb/02/02_08.bvh --seconds 12
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.body.fk import forward_kinematics
from edge.body.rotations import matrix_to_quat, quat_to_matrix
from edge.body.shape import BodyShape
from edge.errors import SiposeError

DEMO_CLIP_PATH = Path(__file__).resolve().parent / "data" / "demo_clip.npz"


class DemoClipError(SiposeError):
    """The bundled clip is missing or malformed (a broken install)."""


@dataclass(frozen=True)
class DemoClip:
    """Motion on the body model (Motion-like: what edge.synth needs), world Y up, `fps` frames a second."""

    name: str
    subject: str
    fps: float
    rot_local: np.ndarray  # (T, 24, 3, 3)
    root_pos_m: np.ndarray  # (T, 3)
    shape: BodyShape
    source: str

    @property
    def n_frames(self) -> int:
        return int(self.rot_local.shape[0])

    @property
    def pos_world_m(self) -> np.ndarray:
        return forward_kinematics(self.rot_local, self.shape, self.root_pos_m)[0]

    @property
    def rot_world_from_joint(self) -> np.ndarray:
        return forward_kinematics(self.rot_local, self.shape, self.root_pos_m)[1]


def load_demo_clip(path: Path = DEMO_CLIP_PATH) -> DemoClip:
    if not path.is_file():
        raise DemoClipError(f"the demo clip {path} is missing: reinstall sipose (it ships in the package)")
    try:
        with np.load(path) as z:
            quat = z["quat_local_wxyz"].astype(np.float64)
            clip = DemoClip(
                name=str(z["name"]),
                subject=str(z["subject"]),
                fps=float(z["fps"]),
                rot_local=quat_to_matrix(quat / np.linalg.norm(quat, axis=-1, keepdims=True)),
                root_pos_m=z["root_pos_m"].astype(np.float64),
                shape=BodyShape(z["bone_lengths_m"].astype(np.float64)),
                source=str(z["source"]),
            )
    except (OSError, KeyError, ValueError) as exc:
        raise DemoClipError(f"the demo clip {path} is unreadable ({exc}): reinstall sipose") from None
    if clip.root_pos_m.shape != (clip.n_frames, 3):
        raise DemoClipError(f"the demo clip {path} is malformed: reinstall sipose")
    return clip


def make_demo_clip(bvh: Path, seconds: float, out: Path = DEMO_CLIP_PATH, start_s: float = 0.0) -> Path:
    from edge.mocap.retarget import load_motion

    motion = load_motion(bvh)
    first = int(round(start_s * motion.fps))
    last = first + int(round(seconds * motion.fps))
    if last > motion.n_frames:
        have_s = motion.n_frames / motion.fps
        raise DemoClipError(f"{bvh} has {have_s:.1f} s, fewer than {start_s + seconds} s")
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out,
        name=np.str_(motion.name),
        subject=np.str_(motion.subject),
        fps=np.float64(motion.fps),
        quat_local_wxyz=matrix_to_quat(motion.rot_local[first:last]).astype(np.float32),
        root_pos_m=motion.root_pos_m[first:last].astype(np.float32),
        bone_lengths_m=motion.shape.bone_lengths_m.astype(np.float32),
        source=np.str_(
            f"CMU Graphics Lab mocap, trial {motion.name} ({motion.source}), frames {first}-{last}"
        ),  # noqa: E501
    )
    return out


def main(argv: list[str] | None = None) -> int:
    raw = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=raw)
    parser.add_argument("--bvh", type=Path, required=True)
    parser.add_argument("--seconds", type=float, default=12.0)
    parser.add_argument("--start-s", type=float, default=0.0)
    parser.add_argument("--out", type=Path, default=DEMO_CLIP_PATH)
    args = parser.parse_args(argv)
    path = make_demo_clip(args.bvh, args.seconds, args.out, args.start_s)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
