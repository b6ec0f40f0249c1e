"""Joint-name tables: which BVH joint stands for each of the body model's 24 joints, per conversion.

Matching is by name, never by position in the file. Each known conversion has an exact table
(SMPL joint name -> BVH joint name, None = the conversion has no such joint); a BVH whose names match
no table completely goes through `GENERIC_ALIASES` (normalised names: case, namespace prefixes such
as `mixamorig:` and separators ignored).

Where each body joint sits on a CMU skeleton follows edge.body.make_mean_body (which builds the
template from CMU's ASF skeletons), so that `Motion.shape` and `MEAN_BODY` mean the same bones:
Spine1 = upperback, Spine2 = thorax, Spine3 = lowerneck, Neck = upperneck, Head = head, each at the
start of that CMU bone, and the collar halfway along the clavicle. A table entry is a BVH joint name,
or `(from, to, fraction)`: a point that fraction of the way from joint `from` to its child `to`,
rotating with `from` (the collar: `"lclavicle"`). A body bone j -> k is rotated by
joint j alone; where the BVH rotates that segment with another joint (CMU's `lowerback` rotates the
segment root -> upperback, which the body model's pelvis carries), the two FKs differ; the tests
measure it (tests/test_mocap_retarget.py).

Joints a conversion lacks (`None`, or not found): non-essential ones are made up by
edge.mocap.retarget (at the parent's End Site for a leaf, else on the parent, rotating with it) and
listed in `Motion.unmapped_joints`; missing `ESSENTIAL_JOINTS` are an error.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from edge.body.skeleton import JOINT_NAMES
from edge.errors import SiposeError


class JointMapError(SiposeError):
    """A BVH's joints cannot be mapped onto the 24-joint body (essential joints missing)."""


# Without these the pose is not a body: pelvis, hips, knees, ankles, shoulders, elbows, wrists, head.
ESSENTIAL_JOINTS: tuple[str, ...] = (
    "Pelvis",
    *(f"{side}_{part}" for part in ("Hip", "Knee", "Ankle", "Shoulder", "Elbow", "Wrist") for side in "LR"),
    "Head",
)


Source = str | tuple[str, str, float] | None
"""A table entry: a BVH joint, a point `fraction` of the way from joint `from` to its child `to`, or none."""


def source_names(entry: Source) -> tuple[str, ...]:
    """The BVH joint names an entry needs."""
    if entry is None:
        return ()
    return (entry,) if isinstance(entry, str) else (entry[0], entry[1])


def _table(rows: dict[str, Source]) -> dict[str, Source]:
    missing = [n for n in JOINT_NAMES if n not in rows]
    extra = [n for n in rows if n not in JOINT_NAMES]
    if missing or extra:
        raise JointMapError(f"joint table must name all 24 joints; missing {missing}, unknown {extra}")
    return {n: rows[n] for n in JOINT_NAMES}


def _sided(left: dict[str, Source], right: dict[str, Source], middle: dict[str, Source]) -> dict[str, Source]:
    rows: dict[str, Source] = dict(middle)
    rows.update({f"L_{k}": v for k, v in left.items()})
    rows.update({f"R_{k}": v for k, v in right.items()})
    return _table(rows)


# cgspeed MotionBuilder-friendly (2010 v1.1), 31 joints; CMU ASF name in the comment.
CGSPEED_MB = _sided(
    left={"Hip": "LeftUpLeg", "Knee": "LeftLeg", "Ankle": "LeftFoot", "Foot": "LeftToeBase",  # lfemur ...
          "Collar": "LeftShoulder", "Shoulder": "LeftArm", "Elbow": "LeftForeArm",
          "Wrist": "LeftHand", "Hand": "LeftFingerBase"},  # lwrist, lhand
    right={"Hip": "RightUpLeg", "Knee": "RightLeg", "Ankle": "RightFoot", "Foot": "RightToeBase",
           "Collar": "RightShoulder", "Shoulder": "RightArm", "Elbow": "RightForeArm",
           "Wrist": "RightHand", "Hand": "RightFingerBase"},
    middle={"Pelvis": "Hips", "Spine1": "Spine", "Spine2": "Spine1", "Spine3": "Neck",
            "Neck": "Neck1", "Head": "Head"},  # root, upperback, thorax, lowerneck, upperneck, head
)  # fmt: skip

# CMU ASF bone names as BVH joints: cmu_amc2bvh/ (unknown converter) and cmu_asfamc/ (ours).
CMU_ASF = _sided(
    left={"Hip": "lfemur", "Knee": "ltibia", "Ankle": "lfoot", "Foot": "ltoes", "Collar": "lclavicle",
          "Shoulder": "lhumerus", "Elbow": "lradius", "Wrist": "lwrist", "Hand": "lhand"},
    right={"Hip": "rfemur", "Knee": "rtibia", "Ankle": "rfoot", "Foot": "rtoes", "Collar": "rclavicle",
           "Shoulder": "rhumerus", "Elbow": "rradius", "Wrist": "rwrist", "Hand": "rhand"},
    middle={"Pelvis": "hip", "Spine1": "upperback", "Spine2": "thorax", "Spine3": "lowerneck",
            "Neck": "upperneck", "Head": "head"},
)  # fmt: skip

# cgspeed 3dsMax-friendly (Biped-style names; the holdout's format). Same CMU topology as MB: Chest =
# upperback, Chest2 = thorax, Neck = upperneck.
CGSPEED_3DSMAX = _sided(
    left={"Hip": "LeftHip", "Knee": "LeftKnee", "Ankle": "LeftAnkle", "Foot": "LeftToe",
          "Collar": "LeftCollar",
          "Shoulder": "LeftShoulder", "Elbow": "LeftElbow", "Wrist": "LeftWrist", "Hand": "lhand"},
    right={"Hip": "RightHip", "Knee": "RightKnee", "Ankle": "RightAnkle", "Foot": "RightToe",
           "Collar": "RightCollar", "Shoulder": "RightShoulder", "Elbow": "RightElbow", "Wrist": "RightWrist",
           "Hand": "rhand"},
    middle={"Pelvis": "Hips", "Spine1": "Chest", "Spine2": "Chest2", "Spine3": "lowerneck",
            "Neck": "Neck", "Head": "Head"},
)  # fmt: skip

# cgspeed Daz-friendly, 43 joints, one fixed Daz figure. It has two spine joints (abdomen, chest) for
# the body model's three: Spine3 is put on the chest -> neck segment at the height where the collars
# branch off (19.26 of 22.19 units), as CMU's clavicles branch at Spine3; the middle finger base stands
# for the hand; no toes (L_Foot comes from the foot's End Site). Daz's root `hip` sits 2.6 units *below*
# the thigh joints; the body model's pelvis sits about 9 cm above them (CMU's root: 10 cm), so the
# pelvis is the point 0.56 of the way up the hip -> abdomen segment (11.6 units up, rotating with `hip`).
CGSPEED_DAZ = _sided(
    left={"Hip": "lThigh", "Knee": "lShin", "Ankle": "lFoot", "Foot": None, "Collar": "lCollar",
          "Shoulder": "lShldr", "Elbow": "lForeArm", "Wrist": "lHand", "Hand": "lMid1"},
    right={"Hip": "rThigh", "Knee": "rShin", "Ankle": "rFoot", "Foot": None, "Collar": "rCollar",
           "Shoulder": "rShldr", "Elbow": "rForeArm", "Wrist": "rHand", "Hand": "rMid1"},
    middle={"Pelvis": ("hip", "abdomen", 0.56), "Spine1": "abdomen", "Spine2": "chest",
            "Spine3": ("chest", "neck", 0.868), "Neck": "neck",
            "Head": "head"},
)  # fmt: skip

# sipose's own BVH (edge.mocap.bvh_write): the body model's joint names, metres, the subject's bone lengths.
SIPOSE = _table({name: name for name in JOINT_NAMES})

CONVERSIONS: dict[str, dict[str, Source]] = {
    "sipose": SIPOSE,
    "cgspeed_mb": CGSPEED_MB,
    "cgspeed_daz": CGSPEED_DAZ,
    "cgspeed_3dsmax": CGSPEED_3DSMAX,
    "cmu_asf": CMU_ASF,
}

# The manifests' `format` column -> conversion name.
MANIFEST_FORMATS: dict[str, str] = {
    "cgspeed-MB": "cgspeed_mb",
    "cgspeed-DAZ": "cgspeed_daz",
    "cgspeed-3dsMax": "cgspeed_3dsmax",
    "CMU-ASF-BVH": "cmu_asf",
}

# Conversions whose frame 0 is Hahne's added T-pose (dropped by edge.mocap.retarget).
TPOSE_FRAME0_CONVERSIONS: frozenset[str] = frozenset({"cgspeed_mb", "cgspeed_daz"})

# Metres per file unit. CMU ASF unit: `:units length 0.45` = 1/0.45 inch = 0.056444 m (CMU FAQ).
CMU_UNIT_M = 2.54 / 100.0 / 0.45
UNIT_M: dict[str, float] = {"sipose": 1.0, "cgspeed_mb": CMU_UNIT_M, "cmu_asf": CMU_UNIT_M,
                            "cgspeed_3dsmax": CMU_UNIT_M, "cgspeed_daz": 0.01}  # fmt: skip

# Bone lengths are the captured subject's own (the Daz files are all one fixed figure).
SUBJECTS_OWN_SHAPE: frozenset[str] = frozenset({"sipose", "cgspeed_mb", "cmu_asf", "cgspeed_3dsmax"})

# Any other rig: candidate names per joint, normalised by `normalize_name`, best first. The left side
# is written out; right-side candidates are derived by `_mirror_alias`.
_LEFT_ALIASES: dict[str, tuple[str, ...]] = {
    "Hip": ("leftupleg", "leftthigh", "lthigh", "thighl", "lupleg", "leftupperleg", "upperlegl", "lfemur",
            "lefthip", "lhip", "hipl"),
    "Knee": ("leftleg", "leftshin", "lshin", "shinl", "leftknee", "lknee", "leftlowerleg", "lowerlegl",
             "calfl", "lcalf", "ltibia", "kneel"),
    "Ankle": ("leftfoot", "lfoot", "footl", "leftankle", "lankle", "anklel"),
    "Foot": ("lefttoebase", "lefttoe", "lefttoes", "ltoebase", "ltoe", "ltoes", "toebasel", "toel", "toesl",
             "balll", "lball"),
    "Collar": ("leftshoulder", "leftcollar", "lcollar", "leftclavicle", "lclavicle", "claviclel",
               "shoulderl"),
    "Shoulder": ("leftarm", "leftupperarm", "lupperarm", "upperarml", "lshldr", "lhumerus", "larm", "arml"),
    "Elbow": ("leftforearm", "lforearm", "forearml", "leftlowerarm", "lowerarml", "leftelbow", "lelbow",
              "lradius", "elbowl"),
    "Wrist": ("lefthand", "lhand", "handl", "leftwrist", "lwrist", "wristl"),
    "Hand": ("lefthandmiddle1", "lmid1", "leftmiddle1", "middle1l", "leftfingerbase", "lfingers",
             "lefthandindex1"),
}  # fmt: skip
_MIDDLE_ALIASES: dict[str, tuple[str, ...]] = {
    "Pelvis": ("hips", "hip", "pelvis", "root"),
    "Spine1": ("spine", "lowerback", "abdomen", "spine01", "spine0", "torso"),
    "Spine2": ("spine1", "upperback", "chest", "spine02", "spine001"),
    "Spine3": ("spine2", "chest2", "upperchest", "thorax", "spine03", "spine3"),
    "Neck": ("neck", "lowerneck", "neck01", "neck1"),
    "Head": ("head",),
}


def normalize_name(name: str) -> str:
    """Lower case, namespace (`mixamorig:`, `Armature|`) and rig prefixes dropped, separators removed."""
    base = re.split(r"[:|]", name)[-1].lower()
    base = re.sub(r"^(mixamorig|bip0?0?1|character\d*_|cc_base_|def-|b_|j_bip_c_)", "", base)
    return re.sub(r"[^a-z0-9]", "", base)


def _mirror_alias(alias: str) -> str:
    """The right-side spelling of a left-side alias (left... -> right..., l... -> r..., ...l -> ...r)."""
    if alias.startswith("left"):
        return "right" + alias[4:]
    if alias.endswith("l") and (not alias.startswith("l") or alias.startswith("lower")):
        return alias[:-1] + "r"
    if alias.startswith("l"):
        return "r" + alias[1:]
    raise JointMapError(f"alias {alias!r} has no side marker")


GENERIC_ALIASES: dict[str, tuple[str, ...]] = {
    **_MIDDLE_ALIASES,
    **{f"L_{k}": v for k, v in _LEFT_ALIASES.items()},
    **{f"R_{k}": tuple(_mirror_alias(a) for a in v) for k, v in _LEFT_ALIASES.items()},
}


@dataclass(frozen=True)
class JointMapping:
    """The outcome of matching a file's joint names: conversion, and BVH name per body joint (or None)."""

    conversion: str  # a CONVERSIONS key, or "generic"
    sources: tuple[Source, ...]  # (24,) where each body joint comes from, None = unmapped

    @property
    def unmapped(self) -> list[str]:
        return [JOINT_NAMES[j] for j, n in enumerate(self.sources) if n is None]


def detect_conversion(bvh_names: list[str] | tuple[str, ...]) -> str | None:
    """The known conversion whose every table name is among `bvh_names` (the largest such table), or None."""
    present = set(bvh_names)
    best, best_count = None, 0
    for conversion, table in CONVERSIONS.items():
        wanted = [n for entry in table.values() for n in source_names(entry)]
        if all(n in present for n in wanted) and len(wanted) > best_count:
            best, best_count = conversion, len(wanted)
    return best


def map_joints(
    bvh_names: list[str] | tuple[str, ...], conversion: str | None = None, source: str = ""
) -> JointMapping:
    """Map a file's joint names onto the 24 body joints; `conversion` None detects it.

    Raises JointMapError naming the essential joints that could not be found and the file's names.
    """
    names = list(bvh_names)
    if conversion is None:
        conversion = detect_conversion(names)
    if conversion is not None and conversion != "generic":
        if conversion not in CONVERSIONS:
            raise JointMapError(f"unknown conversion {conversion!r}; expected one of {sorted(CONVERSIONS)}")
        table = CONVERSIONS[conversion]
        mapped = tuple(e if all(n in names for n in source_names(e)) else None for e in table.values())
    else:
        conversion = "generic"
        by_norm: dict[str, str] = {}
        for n in names:
            by_norm.setdefault(normalize_name(n), n)
        used: set[str] = set()
        found: list[Source] = []
        for joint in JOINT_NAMES:
            candidates = (by_norm[a] for a in GENERIC_ALIASES[joint] if a in by_norm)
            hit = next((c for c in candidates if c not in used), None)
            if hit is not None:
                used.add(hit)
            found.append(hit)
        mapped = tuple(found)
    mapping = JointMapping(conversion, mapped)
    missing = [n for n in ESSENTIAL_JOINTS if n in mapping.unmapped]
    if missing:
        where = f"{source}: " if source else ""
        raise JointMapError(
            f"{where}cannot map the essential body joints {missing} ({conversion} names); the file's joints "
            f"are {names}. Add the rig's names to edge.mocap.joint_map.GENERIC_ALIASES."
        )
    return mapping
