"""The six pod sites on the body and the pods' world axes: shared by the runtime calibration and synthesis.

Each pod sits on a body segment (IMU_SITE_ORDER on IMU_JOINTS) at a point on the skin, not on the joint:
shank front 40 % down from the knee, back of the forearm 60 % towards the wrist, sacrum, forehead; with a
nominal strap-on mounting (`SensorSite.nominal_rot_bone_from_sensor`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.body.skeleton import IMU_JOINTS, IMU_SITE_ORDER, JOINT_INDEX

# The pod's world is Z up (PROTOCOL.md), the body model's is Y up. A cyclic axis permutation, so the
# heading is arbitrary but fixed: pod x = model z (the rest pose's forward), y = model x, z = model y.
ROT_ZUP_FROM_YUP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
ROT_ZUP_FROM_YUP.flags.writeable = False


@dataclass(frozen=True)
class SensorSite:
    """Where one pod sits on its segment, in the segment's rest frame (Y up, +Z front, +X body's left).

    The sensor point is `along_fraction` of the way from the segment's joint to `toward_joint`, plus
    `surface_offset_m` out to the skin. The nominal mounting puts the pod's z axis out of the skin and its
    x axis along the segment (`x_axis_bone`)."""

    name: str
    joint: int
    toward_joint: int | None
    along_fraction: float
    surface_offset_m: tuple[float, float, float]
    x_axis_bone: tuple[float, float, float]
    z_axis_bone: tuple[float, float, float]

    def point_in_bone_m(self, offsets_m: np.ndarray) -> np.ndarray:
        """The sensor point (3,) in the segment's frame, for rest offsets (24, 3) of a body shape."""
        point = np.array(self.surface_offset_m, dtype=np.float64)
        if self.toward_joint is not None:
            point += self.along_fraction * offsets_m[self.toward_joint]
        return point

    def nominal_rot_bone_from_sensor(self) -> np.ndarray:
        """(3, 3) whose columns are the sensor's x, y, z axes in the segment's frame."""
        x = np.array(self.x_axis_bone, dtype=np.float64)
        z = np.array(self.z_axis_bone, dtype=np.float64)
        return np.stack([x, np.cross(z, x), z], axis=-1)


def _site(name: str, toward: str | None, fraction: float, surface, x_axis, z_axis) -> SensorSite:
    toward_joint = None if toward is None else JOINT_INDEX[toward]
    return SensorSite(name, IMU_JOINTS[name], toward_joint, fraction, surface, x_axis, z_axis)


# In the T-pose the palms face down, so the back of the forearm faces +Y; the shank's front is +Z.
_SITE_TABLE = {
    "pelvis": _site("pelvis", None, 0.0, (0.0, 0.0, -0.10), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
    "head": _site("head", None, 0.0, (0.0, 0.09, 0.09), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    "left_forearm": _site("left_forearm", "L_Wrist", 0.6, (0.0, 0.03, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "right_forearm": _site(
        "right_forearm", "R_Wrist", 0.6, (0.0, 0.03, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)
    ),
    "left_lower_leg": _site(
        "left_lower_leg", "L_Ankle", 0.4, (0.0, 0.0, 0.05), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)
    ),
    "right_lower_leg": _site(
        "right_lower_leg", "R_Ankle", 0.4, (0.0, 0.0, 0.05), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0)
    ),
}
SENSOR_SITES: tuple[SensorSite, ...] = tuple(_SITE_TABLE[name] for name in IMU_SITE_ORDER)
