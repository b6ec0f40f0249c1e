"""Write edge/body/mean_body.json: the rest-pose bone directions and the mean bone lengths of real adults.

Run: `python -m edge.body.make_mean_body --mocap ../shared/data/mocap [--out edge/body/mean_body.json]`.

Joint definitions are edge.mocap's: a body joint is the BVH joint its table names (joint_map.CMU_ASF for
CMU skeletons; a BVH joint sits at the start of the ASF bone of the same name), so the mean body and
every `Motion.shape` measure the same bones.

Lengths: one vote per subject, `load_motion(first trial).shape` of every subject whose file carries
its own bone lengths (`shape_is_subjects_own`: cgspeed-MB `cmu_mb/`, CMU-ASF-BVH `cmu_asfamc/` and
`cmu_amc2bvh/`; one file per subject, the complete `cmu_asfamc/` conversion preferred). The cgspeed
conversions give the thorax and wrist zero length (a conversion artefact, see the data README), so a
zero vote for a bone that the complete skeletons have is left out of that bone's mean.

Directions: CMU's original ASF skeletons (`cmu_asfamc/source_asfamc/NN/NN.asf.gz`; bone `direction` x
`length` in the global rest frame, CMU axes = ours: Y up, +Z forward, +X left), made a T-pose: CMU's
rest legs splay 20 degrees outward, so each leg chain (thigh, shank, foot) is turned about its hip by
the smallest rotation that points the thigh straight down (as Hahne's cgspeed T-pose frame does);
arms are already straight out. Unit directions are averaged over subjects; left and right are
averaged with x mirrored, so the template and the mean are exactly symmetric. A bone of zero length
in every subject (CMU's Pelvis -> Spine1: `lowerback` sits on the root) gets direction +Y.
"""

from __future__ import annotations

import argparse
import gzip
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.body.shape import MEAN_BODY_PATH, MIRROR_BONES, BodyShape, ShapeError
from edge.body.skeleton import JOINT_NAMES, N_BONES, N_JOINTS, PARENTS
from edge.mocap.joint_map import CMU_ASF

INCH_M = 0.0254
_LEG_CHAINS = ((1, (4, 7, 10)), (2, (5, 8, 11)))  # hip joint, the joints below it


class AsfError(ShapeError):
    """An ASF skeleton file lacks a bone or field the mean body needs."""


@dataclass(frozen=True)
class AsfSkeleton:
    """Rest-pose bone geometry of one ASF file, in metres, global frame."""

    name: str
    start_m: dict[str, np.ndarray]  # bone name -> (3,) rest position of the bone's start
    vector_m: dict[str, np.ndarray]  # bone name -> (3,) direction x length


def parse_asf(path: Path) -> AsfSkeleton:
    """Bone directions, lengths and hierarchy of an ASF (.asf or .asf.gz); lengths converted to metres."""
    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "rt") as handle:
        lines = [line.split("#")[0].strip() for line in handle]
    length_unit = 1.0
    bones: dict[str, np.ndarray] = {}
    parents: dict[str, str] = {}
    section = ""
    current: dict[str, object] = {}
    for line in lines:
        if not line:
            continue
        if line.startswith(":"):
            section = line.split()[0]
            continue
        words = line.split()
        if section == ":units" and words[0] == "length":
            length_unit = float(words[1])
        elif section == ":bonedata":
            if words[0] == "begin":
                current = {}
            elif words[0] == "end":
                if "name" not in current or "direction" not in current or "length" not in current:
                    raise AsfError(f"{path}: a bone lacks name/direction/length: {current}")
                bones[str(current["name"])] = np.asarray(current["direction"]) * float(current["length"])
            elif words[0] == "name":
                current["name"] = words[1]
            elif words[0] == "direction":
                current["direction"] = np.array([float(w) for w in words[1:4]])
            elif words[0] == "length":
                current["length"] = float(words[1])
        elif section == ":hierarchy" and words[0] not in ("begin", "end"):
            for child in words[1:]:
                parents[child] = words[0]
    # ASF lengths are in units of (1 / length_unit) inches: CMU's 0.45 gives 0.056444 m per unit.
    scale_m = INCH_M / length_unit
    vector_m = {name: vec * scale_m for name, vec in bones.items()}
    start_m: dict[str, np.ndarray] = {}

    def start_of(bone: str) -> np.ndarray:
        if bone not in start_m:
            parent = parents.get(bone)
            if parent is None:
                raise AsfError(f"{path}: bone {bone!r} is not in the hierarchy")
            start_m[bone] = np.zeros(3) if parent == "root" else start_of(parent) + vector_m[parent]
        return start_m[bone]

    for bone in vector_m:
        start_of(bone)
    return AsfSkeleton(Path(path).name.split(".")[0], start_m, vector_m)


def tpose_joints_m(skeleton: AsfSkeleton) -> np.ndarray:
    """(24, 3) joint positions of the subject in our T-pose (pelvis at the origin)."""
    pos = np.zeros((N_JOINTS, 3))
    for joint, name in enumerate(JOINT_NAMES[1:], start=1):
        entry = CMU_ASF[name]  # a bone name, or (from, to, fraction): part way from one bone start to another
        start, end, fraction = (entry, entry, 0.0) if isinstance(entry, str) or entry is None else entry
        if start not in skeleton.start_m or end not in skeleton.start_m:
            raise AsfError(
                f"ASF skeleton {skeleton.name} lacks bone {start!r} or {end!r} (needed for {name})"
            )
        pos[joint] = (1 - fraction) * skeleton.start_m[start] + fraction * skeleton.start_m[end]
    for hip, below in _LEG_CHAINS:
        thigh = pos[below[0]] - pos[hip]
        rot = _rotation_between(thigh, np.array([0.0, -1.0, 0.0]))
        pos[list(below)] = pos[hip] + (pos[list(below)] - pos[hip]) @ rot.T
    return pos


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction a onto direction b (not antiparallel)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        return np.eye(3)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def bone_offsets_m(joints_m: np.ndarray) -> np.ndarray:
    """(24, 3) joint positions -> (23, 3) offset of each bone (child minus parent)."""
    return joints_m[1:] - joints_m[list(PARENTS[1:])]


def symmetrise(per_bone: np.ndarray, is_vector: bool) -> np.ndarray:
    """Average each bone with its mirror partner ((23,) lengths, or (23, 3) vectors with x negated)."""
    partner = per_bone[list(MIRROR_BONES)]
    if is_vector:
        partner = partner * np.array([-1.0, 1.0, 1.0])
    return 0.5 * (per_bone + partner)


def template_directions(asf_paths: list[Path]) -> np.ndarray:
    """(23, 3) symmetric unit rest directions, averaged over the T-posed ASF skeletons."""
    votes = []
    for path in asf_paths:
        offsets = bone_offsets_m(tpose_joints_m(parse_asf(path)))  # (23, 3)
        norm = np.linalg.norm(offsets, axis=1, keepdims=True)
        votes.append(np.where(norm > 1e-9, offsets / np.maximum(norm, 1e-12), 0.0))
    dirs = np.array([symmetrise(v, True) for v in votes]).sum(axis=0)  # (23, 3)
    for bone in range(N_BONES):  # exact symmetry: the midline bones have x = 0
        if MIRROR_BONES[bone] == bone:
            dirs[bone, 0] = 0.0
    norm = np.linalg.norm(dirs, axis=1, keepdims=True)
    return np.where(norm > 1e-9, dirs / np.maximum(norm, 1e-12), np.array([0.0, 1.0, 0.0]))


def subject_shapes(trial_paths: list[Path]) -> list[tuple[str, str, np.ndarray]]:
    """(subject, file, (23,) bone lengths m) per subject, via edge.mocap.retarget.load_motion."""
    from edge.mocap.retarget import load_motion

    out = []
    seen: set[str] = set()
    for path in trial_paths:
        motion = load_motion(path)
        if not motion.shape_is_subjects_own or motion.subject in seen:
            continue
        seen.add(motion.subject)
        out.append((motion.subject, str(path), motion.shape.bone_lengths_m))
    return out


def build_mean_body(asf_paths: list[Path], trial_paths: list[Path]) -> dict:
    """The mean_body.json document: directions from the ASF skeletons, lengths one vote per subject."""
    dirs = template_directions(asf_paths)
    shapes = subject_shapes(trial_paths)
    lengths = np.array([symmetrise(length, False) for _, _, length in shapes])  # (S, 23)
    # A zero vote where other subjects have the bone is the cgspeed thorax/wrist artefact, not a body.
    present = lengths.max(axis=0) > 1e-3
    valid = (lengths > 1e-3) | ~present
    counts = valid.sum(axis=0)
    mean = np.where(valid, lengths, 0.0).sum(axis=0) / counts
    var = np.where(valid, (lengths - mean) ** 2, 0.0).sum(axis=0) / np.maximum(counts - 1, 1)
    return {
        "description": (
            "Rest-pose (T-pose) unit bone directions and mean bone lengths of the body model from real "
            "CMU subjects with their own bone lengths, one vote per subject; see edge/body/make_mean_body.py."
        ),
        "command": "python -m edge.body.make_mean_body --mocap ../shared/data/mocap",
        "bones": [f"{JOINT_NAMES[b]}<-{JOINT_NAMES[PARENTS[b]]}" for b in range(1, N_JOINTS)],
        "template_directions": [[round(float(v), 8) for v in row] for row in dirs],
        "mean_bone_lengths_m": [round(float(v), 6) for v in mean],
        "std_bone_lengths_m": [round(float(v), 6) for v in np.sqrt(var)],
        "votes_per_bone": counts.tolist(),
        "direction_sources": [str(p.name) for p in asf_paths],
        "subjects": [
            {"subject": subj, "file": Path(f).name, "bone_lengths_m": [round(float(v), 6) for v in length]}
            for subj, f, length in shapes
        ],
    }


def asf_files(mocap_dir: Path) -> list[Path]:
    """One ASF per subject under `cmu_asfamc/source_asfamc/`, sorted by subject number."""
    found = sorted(
        (mocap_dir / "cmu_asfamc" / "source_asfamc").glob("*/*.asf.gz"), key=lambda p: int(p.parent.name)
    )
    if not found:
        raise AsfError(
            f"no cmu_asfamc/source_asfamc/*/*.asf.gz under {mocap_dir}; expected the shared mocap folder"
        )
    return found


OWN_SHAPE_FOLDERS: tuple[str, ...] = ("cmu_asfamc", "cmu_mb", "cmu_amc2bvh")  # complete skeletons first


def first_trials(mocap_dir: Path) -> list[Path]:
    """The first trial file of every subject folder in `OWN_SHAPE_FOLDERS` (one file per subject)."""
    out = []
    for folder in OWN_SHAPE_FOLDERS:
        for subject_dir in sorted((mocap_dir / folder).glob("*/")):
            trials = sorted(subject_dir.glob("*.bvh")) + sorted(subject_dir.glob("*.bvh.gz"))
            if subject_dir.name != "source_asfamc" and trials:
                out.append(trials[0])
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mocap", type=Path, required=True, help="the shared mocap folder")
    parser.add_argument("--out", type=Path, default=MEAN_BODY_PATH)
    args = parser.parse_args(argv)
    doc = build_mean_body(asf_files(args.mocap), first_trials(args.mocap))
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    mean = BodyShape(np.array(doc["mean_bone_lengths_m"]))
    print(
        f"wrote {args.out}: {len(doc['subjects'])} subjects, "
        f"mean bone lengths sum {mean.bone_lengths_m.sum():.3f} m"
    )


if __name__ == "__main__":
    main()
