"""The VMC protocol, performer side: each PoseFrame as OSC bundles over UDP (VSeeFace, EVMC4U, Warudo).

VMC (protocol.vmc.info, "Marionette spec") messages sent per frame, in this order:
    /VMC/Ext/OK (i)loaded=1 (i)calibration state=3 calibrated (i)calibration mode=0 (i)tracking=1
    /VMC/Ext/T (f)t_pose_s
    /VMC/Ext/Root/Pos (s)"root" (f)p.x p.y p.z (f)q.x q.y q.z q.w    the model root, absolute
    /VMC/Ext/Bone/Pos (s)name (f)p.x p.y p.z (f)q.x q.y q.z q.w      per bone, LOCAL pose
Bone names are Unity's HumanBodyBones; `BONE_MAP` maps the SMPL joints onto them one to one (the
hierarchies match, so a joint's local rotation is the bone's local rotation). Receivers apply them to a
humanoid whose bones are world-aligned (identity) in the T-pose, as VRM 0.x normalised models are; our
rest pose is a T-pose with identity rotations too, so no per-bone rest correction is needed.

Unity is left-handed (Y up, +Z forward, +X the character's right); our frame is right-handed (Y up, +Z
forward, +X the body's LEFT). The mirror M = diag(-1, 1, 1) maps one onto the other: p_unity = M p, and a
rotation R becomes M R M, whose quaternion is (w, x, -y, -z) of R's (w, x, y, z); VMC sends x, y, z, w.

`root_mode` says where the pelvis's world pose goes (FORMAT.md); either way root o hips = the pelvis:
- "hips" (default): Root/Pos is the identity at the world origin, Hips carries the pelvis pose. Receivers
  that apply only bone rotations still turn the body.
- "root": Root/Pos carries the pelvis orientation and the position of the avatar's root (the pelvis
  minus its rest offset above the feet), Hips its rest offset and identity. Receivers that move the root
  but not the bones still walk the avatar.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from edge.body.shape import MEAN_BODY, BodyShape
from edge.body.skeleton import FOOT_JOINTS, JOINT_INDEX
from edge.output import OutputError
from edge.output.osc import TIMETAG_IMMEDIATELY, OscMessage, bundle_from_encoded, encode_message
from edge.output.pose import PoseFrame
from edge.output.udp import SendStats, UdpSink

DEFAULT_VMC_ADDRESS = "127.0.0.1:39539"  # the marionette's (receiver's) default port in VMC apps
# One Ethernet frame (1500 MTU - IP - UDP headers, with margin): a bundle that fits is never IP-fragmented,
# where losing one fragment would lose the whole frame's bones.
DEFAULT_MAX_DATAGRAM_BYTES = 1400
_MIN_DATAGRAM_BYTES = 256  # the largest single VMC message we send is about 90 bytes

# SMPL joint -> Unity HumanBodyBones, in joint order. L_Hand / R_Hand (22, 23: the finger base, a leaf)
# have no humanoid bone of their own (Unity's LeftHand is the wrist joint) and are not sent.
BONE_MAP: dict[str, str] = {
    "Pelvis": "Hips",
    "L_Hip": "LeftUpperLeg",
    "R_Hip": "RightUpperLeg",
    "Spine1": "Spine",
    "L_Knee": "LeftLowerLeg",
    "R_Knee": "RightLowerLeg",
    "Spine2": "Chest",
    "L_Ankle": "LeftFoot",
    "R_Ankle": "RightFoot",
    "Spine3": "UpperChest",
    "L_Foot": "LeftToes",
    "R_Foot": "RightToes",
    "Neck": "Neck",
    "L_Collar": "LeftShoulder",
    "R_Collar": "RightShoulder",
    "Head": "Head",
    "L_Shoulder": "LeftUpperArm",
    "R_Shoulder": "RightUpperArm",
    "L_Elbow": "LeftLowerArm",
    "R_Elbow": "RightLowerArm",
    "L_Wrist": "LeftHand",
    "R_Wrist": "RightHand",
}
BONE_JOINTS: tuple[tuple[int, str], ...] = tuple((JOINT_INDEX[j], bone) for j, bone in BONE_MAP.items())
_MIRROR = np.array([-1.0, 1.0, 1.0])
ROOT_MODES = ("hips", "root")


def unity_from_smpl_pos(p_m: np.ndarray) -> np.ndarray:
    """(..., 3) right-handed positions -> Unity's left-handed ones (x negated)."""
    return np.asarray(p_m, dtype=np.float64) * _MIRROR


smpl_from_unity_pos = unity_from_smpl_pos  # the mirror is its own inverse


def unity_from_smpl_quat(quat_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) right-handed (w, x, y, z) -> Unity's (x, y, z, w) of the mirrored rotation M R M."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    return np.stack([q[..., 1], -q[..., 2], -q[..., 3], q[..., 0]], axis=-1)


def smpl_from_unity_quat(quat_xyzw: np.ndarray) -> np.ndarray:
    """(..., 4) Unity (x, y, z, w) -> right-handed (w, x, y, z); the inverse of `unity_from_smpl_quat`."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    return np.stack([q[..., 3], q[..., 0], -q[..., 1], -q[..., 2]], axis=-1)


def hips_rest_offset_m(shape: BodyShape) -> np.ndarray:
    """(3,) the pelvis joint above the feet in the rest pose (our frame): a standing avatar's hips."""
    rest = shape.rest_positions_m()
    return np.array([0.0, -float(np.mean(rest[list(FOOT_JOINTS), 1])), 0.0])


def vmc_messages(
    frame: PoseFrame, shape: BodyShape = MEAN_BODY, root_mode: Literal["hips", "root"] = "hips"
) -> list[OscMessage]:
    """The VMC messages of one frame (module docstring), bone local positions from `shape`'s rest offsets."""
    if root_mode not in ROOT_MODES:
        raise OutputError(f"root_mode {root_mode!r} unknown; expected one of {ROOT_MODES}")
    quat_u = unity_from_smpl_quat(frame.quat_local_wxyz())  # (24, 4) x, y, z, w
    offsets_u = unity_from_smpl_pos(shape.offsets_m())  # (24, 3) local positions
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    if root_mode == "hips":
        root_p, root_q = np.zeros(3), identity
        hips_p, hips_q = unity_from_smpl_pos(frame.root_pos_m), quat_u[0]
    else:
        hips_rest = hips_rest_offset_m(shape)
        root_p = unity_from_smpl_pos(frame.root_pos_m - frame.rot_local[0] @ hips_rest)
        root_q, hips_p, hips_q = quat_u[0], unity_from_smpl_pos(hips_rest), identity
    messages = [
        OscMessage("/VMC/Ext/OK", (1, 3, 0, 1)),
        OscMessage("/VMC/Ext/T", (frame.t_pose_s,)),
        OscMessage("/VMC/Ext/Root/Pos", ("root", *map(float, root_p), *map(float, root_q))),
    ]
    for joint, bone in BONE_JOINTS:
        p, q = (hips_p, hips_q) if joint == 0 else (offsets_u[joint], quat_u[joint])
        messages.append(OscMessage("/VMC/Ext/Bone/Pos", (bone, *map(float, p), *map(float, q))))
    return messages


def pack_bundles(
    messages: list[OscMessage], max_datagram_bytes: int, timetag: int = TIMETAG_IMMEDIATELY
) -> list[bytes]:
    """Messages, in order, into as few bundles as fit in `max_datagram_bytes` each.

    A bundle costs 16 bytes ("#bundle" and the time tag) plus 4 bytes of size per message.
    """
    bundles: list[bytes] = []
    current: list[bytes] = []
    size = 16
    for msg in messages:
        encoded = encode_message(msg)
        if 16 + 4 + len(encoded) > max_datagram_bytes:
            raise OutputError(
                f"message {msg.address} ({len(encoded)} B) alone exceeds {max_datagram_bytes} B"
            )
        if size + 4 + len(encoded) > max_datagram_bytes:
            bundles.append(bundle_from_encoded(timetag, current))
            current, size = [], 16
        current.append(encoded)
        size += 4 + len(encoded)
    if current:
        bundles.append(bundle_from_encoded(timetag, current))
    return bundles


class VmcSender:
    """Sends each frame as VMC bundles to a marionette (a VMC receiver); never blocks or raises on send.

    The OSC time tag is "immediately": receivers apply a frame when it arrives (the frame time is in
    /VMC/Ext/T), and a host clock unlike the receiver's would otherwise delay or drop it.
    """

    def __init__(
        self,
        address: str = DEFAULT_VMC_ADDRESS,
        *,
        shape: BodyShape = MEAN_BODY,
        root_mode: Literal["hips", "root"] = "hips",
        max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES,
        broadcast: bool = False,
    ) -> None:
        if root_mode not in ROOT_MODES:
            raise OutputError(f"root_mode {root_mode!r} unknown; expected one of {ROOT_MODES}")
        if max_datagram_bytes < _MIN_DATAGRAM_BYTES:
            raise OutputError(f"max_datagram_bytes {max_datagram_bytes} is below {_MIN_DATAGRAM_BYTES}")
        self.shape = shape
        self.root_mode = root_mode
        self._sink = UdpSink(address, broadcast=broadcast, max_datagram_bytes=max_datagram_bytes)

    @property
    def stats(self) -> SendStats:
        return self._sink.stats

    def send(self, frame: PoseFrame) -> int:
        """Send one frame; returns how many of its datagrams went out (the rest are counted in `stats`)."""
        messages = vmc_messages(frame, self.shape, self.root_mode)
        return sum(self._sink.send(b) for b in pack_bundles(messages, self._sink.max_datagram_bytes))

    def close(self) -> None:
        self._sink.close()

    def __enter__(self) -> VmcSender:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
