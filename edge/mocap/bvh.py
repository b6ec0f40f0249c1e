"""BVH files: parse the hierarchy and motion, and run the file's own forward kinematics.

Reads plain or gzip-compressed BVH (detected by the gzip magic bytes, not the file name), with LF or
CRLF line ends, tabs or spaces, `End Site` blocks, any channel order and any mix of position and
rotation channels per joint (3-channel rotation joints, 6-channel joints as FreeMoCap writes them).

Conventions of the format, as this module applies them:
- A joint's rotation channels compose in the listed order, R = R_c1 @ R_c2 @ R_c3 (intrinsic, as
  edge.body.rotations.euler_to_matrix), angles in degrees.
- A joint's position channels *replace* the matching components of its OFFSET (the root's position
  channels are its position; MotionBuilder writes the first frame's position as the root OFFSET).
- All channels zero ("the rest pose") puts every joint frame parallel to the file's world frame.
Lengths stay in the file's units here; edge.mocap.retarget converts to metres.
"""

from __future__ import annotations

import gzip
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.body.rotations import rotation_about
from edge.errors import SiposeError

ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")


class BvhError(SiposeError):
    """A BVH file is malformed; the message names the file, the line and what was expected."""


@dataclass(frozen=True)
class BvhJoint:
    """One joint of the hierarchy (End Sites are not joints; they are kept as `end_site`)."""

    name: str
    parent: int  # index into BvhFile.joints, -1 for the root
    offset: np.ndarray  # (3,) file units, in the parent's frame
    channels: tuple[str, ...]  # as listed, e.g. ("Zrotation", "Yrotation", "Xrotation")
    channel_start: int  # first column of this joint in BvhFile.motion
    end_site: np.ndarray | None  # (3,) offset of the first End Site below this joint, file units
    line: int  # line of the ROOT/JOINT keyword (1-based)


@dataclass(frozen=True)
class BvhFile:
    """A parsed BVH: joints in file order (parents before children) and the raw channel values."""

    path: str
    joints: tuple[BvhJoint, ...]
    frame_time_s: float  # as the header says (may be wrong; see edge.mocap.manifest)
    motion: np.ndarray  # (T, n_channels) degrees and file units, columns in hierarchy order

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def index(self, name: str) -> int:
        """Index of the joint called `name` (exact match)."""
        for i, joint in enumerate(self.joints):
            if joint.name == name:
                return i
        raise BvhError(f"{self.path}: no joint named {name!r}; joints are {list(self.names)}")

    def local_transforms(self, frames: slice | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame local rotations (T, J, 3, 3) and translations (T, J, 3) in file units."""
        values = self.motion if frames is None else self.motion[frames]  # (T, C)
        n_frames = values.shape[0]
        n_joints = len(self.joints)
        rot_parent_from_joint = np.broadcast_to(np.eye(3), (n_frames, n_joints, 3, 3)).copy()
        trans = np.broadcast_to(np.stack([j.offset for j in self.joints]), (n_frames, n_joints, 3)).copy()
        for i, joint in enumerate(self.joints):
            for k, channel in enumerate(joint.channels):
                column = values[:, joint.channel_start + k]
                if channel in ROTATION_CHANNELS:
                    # Multiply on the right: the first listed channel is the outermost factor.
                    rot_parent_from_joint[:, i] = rot_parent_from_joint[:, i] @ rotation_about(
                        channel[0], np.deg2rad(column)
                    )
                else:
                    trans[:, i, POSITION_CHANNELS.index(channel)] = column
        return rot_parent_from_joint, trans

    def forward_kinematics(self, frames: slice | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The file's own FK: joint positions (T, J, 3) file units, rot_world_from_joint (T, J, 3, 3)."""
        rot_local, trans = self.local_transforms(frames)
        rot_world = np.empty_like(rot_local)
        pos_world = np.empty_like(trans)
        for i, joint in enumerate(self.joints):
            if joint.parent < 0:
                rot_world[:, i] = rot_local[:, i]
                pos_world[:, i] = trans[:, i]
            else:
                rot_world[:, i] = rot_world[:, joint.parent] @ rot_local[:, i]
                pos_world[:, i] = pos_world[:, joint.parent] + np.einsum(
                    "tab,tb->ta", rot_world[:, joint.parent], trans[:, i]
                )
        return pos_world, rot_world

    def rest_positions(self) -> np.ndarray:
        """(J, 3) joint positions with every channel zero (offsets only), root at its OFFSET."""
        pos = np.zeros((len(self.joints), 3))
        for i, joint in enumerate(self.joints):
            pos[i] = joint.offset if joint.parent < 0 else pos[joint.parent] + joint.offset
        return pos


def read_text(path: str | Path) -> str:
    """The file's text; gzip by magic bytes; CRLF and lone CR become LF."""
    raw = Path(path).read_bytes()
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise BvhError(f"{path}: gzip data is corrupt ({exc})") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return text.replace("\r\n", "\n").replace("\r", "\n")


def read_bvh(path: str | Path) -> BvhFile:
    """Parse a .bvh or .bvh.gz file."""
    return parse_bvh(read_text(path), str(path))


class _Lines:
    """Token lines with 1-based line numbers, skipping blank lines."""

    def __init__(self, text: str, source: str) -> None:
        self.source = source
        self.lines = text.split("\n")
        self.pos = 0

    def next(self, expected: str) -> tuple[int, list[str]]:
        while self.pos < len(self.lines):
            tokens = self.lines[self.pos].split()
            self.pos += 1
            if tokens:
                return self.pos, tokens
        raise BvhError(f"{self.source}: file ends early; expected {expected}")

    def fail(self, line: int, message: str) -> BvhError:
        return BvhError(f"{self.source}:{line}: {message}")


def _floats(lines: _Lines, line: int, tokens: list[str], what: str) -> np.ndarray:
    try:
        return np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        raise lines.fail(line, f"{what} must be numbers, got {tokens}") from None


def parse_bvh(text: str, source: str = "<string>") -> BvhFile:
    """Parse BVH text (`source` names it in error messages)."""
    lines = _Lines(text.replace("\r\n", "\n").replace("\r", "\n"), source)
    line, tokens = lines.next("HIERARCHY")
    if tokens[0].upper() != "HIERARCHY":
        raise lines.fail(line, f"expected 'HIERARCHY', got {' '.join(tokens)!r}")

    joints: list[dict] = []
    n_channels = 0
    # Stack entries: joint index, or -2 for an End Site block.
    stack: list[int] = []
    line, tokens = lines.next("ROOT")
    while True:
        keyword = tokens[0]
        if keyword in ("ROOT", "JOINT"):
            if (keyword == "ROOT") != (not stack):
                raise lines.fail(line, f"{keyword} at nesting depth {len(stack)}; ROOT must be outermost")
            if len(tokens) < 2:
                raise lines.fail(line, f"{keyword} needs a joint name")
            if stack and stack[-1] == -2:
                raise lines.fail(line, "a JOINT inside an End Site block")
            name = " ".join(tokens[1:])
            parent = stack[-1] if stack else -1
            joints.append(
                {
                    "name": name,
                    "parent": parent,
                    "offset": None,
                    "channels": (),
                    "start": n_channels,
                    "end_site": None,
                    "line": line,
                }
            )
            _, brace = lines.next("'{'")
            if brace != ["{"]:
                raise lines.fail(lines.pos, f"expected '{{' after {keyword} {name}, got {' '.join(brace)!r}")
            stack.append(len(joints) - 1)
        elif keyword == "End":
            if not stack or stack[-1] == -2:
                raise lines.fail(line, "End Site outside a joint")
            _, brace = lines.next("'{'")
            if brace != ["{"]:
                raise lines.fail(lines.pos, f"expected '{{' after End Site, got {' '.join(brace)!r}")
            stack.append(-2)
            line, tokens = lines.next("OFFSET of the End Site")
            if tokens[0] != "OFFSET" or len(tokens) != 4:
                raise lines.fail(line, f"expected 'OFFSET x y z' in End Site, got {' '.join(tokens)!r}")
            owner = joints[stack[-2]]
            if owner["end_site"] is None:
                owner["end_site"] = _floats(lines, line, tokens[1:], "End Site OFFSET")
        elif keyword == "OFFSET":
            if not stack or stack[-1] == -2:
                raise lines.fail(line, "OFFSET outside a joint")
            if len(tokens) != 4:
                raise lines.fail(line, f"expected 'OFFSET x y z', got {' '.join(tokens)!r}")
            joints[stack[-1]]["offset"] = _floats(lines, line, tokens[1:], "OFFSET")
        elif keyword == "CHANNELS":
            if not stack or stack[-1] == -2:
                raise lines.fail(line, "CHANNELS outside a joint")
            try:
                count = int(tokens[1])
            except (IndexError, ValueError):
                raise lines.fail(line, f"expected 'CHANNELS n names...', got {' '.join(tokens)!r}") from None
            names = tuple(tokens[2:])
            if len(names) != count:
                raise lines.fail(line, f"CHANNELS says {count} but lists {len(names)}: {list(names)}")
            for channel in names:
                if channel not in ROTATION_CHANNELS + POSITION_CHANNELS:
                    raise lines.fail(
                        line, f"unknown channel {channel!r}; expected X/Y/Z + 'rotation' or 'position'"
                    )
            if len(set(names)) != len(names):
                raise lines.fail(line, f"repeated channel in {list(names)}")
            joint = joints[stack[-1]]
            joint["channels"] = names
            joint["start"] = n_channels
            n_channels += count
        elif keyword == "}":
            if not stack:
                raise lines.fail(line, "unbalanced '}'")
            stack.pop()
            if not stack:
                break
        else:
            raise lines.fail(line, f"unexpected {keyword!r} in the hierarchy")
        line, tokens = lines.next("'}' or MOTION")

    line, tokens = lines.next("MOTION")
    if tokens[0].upper() == "ROOT":
        raise lines.fail(line, "more than one ROOT; only single-skeleton BVH files are supported")
    if tokens[0].upper() != "MOTION":
        raise lines.fail(line, f"expected 'MOTION', got {' '.join(tokens)!r}")
    line, tokens = lines.next("'Frames: n'")
    if tokens[0] != "Frames:" or len(tokens) != 2 or not tokens[1].isdigit():
        raise lines.fail(line, f"expected 'Frames: n', got {' '.join(tokens)!r}")
    n_frames = int(tokens[1])
    line, tokens = lines.next("'Frame Time: s'")
    if tokens[:2] != ["Frame", "Time:"] or len(tokens) != 3:
        raise lines.fail(line, f"expected 'Frame Time: seconds', got {' '.join(tokens)!r}")
    frame_time_s = float(_floats(lines, line, tokens[2:], "Frame Time")[0])
    if not frame_time_s > 0:
        raise lines.fail(line, f"Frame Time must be > 0 s, got {frame_time_s}")

    first_row_line = lines.pos + 1
    rows = [row for row in lines.lines[lines.pos :] if row.strip()]
    if len(rows) < n_frames:
        raise BvhError(f"{source}: header says Frames: {n_frames} but only {len(rows)} motion lines follow")
    rows = rows[:n_frames]
    try:
        motion = np.array(" ".join(rows).split(), dtype=np.float64)
    except ValueError:
        motion = None
    if motion is None or motion.size != n_frames * n_channels:
        for k, row in enumerate(lines.lines[lines.pos :]):
            tokens = row.split()
            if tokens and len(tokens) != n_channels:
                raise lines.fail(
                    lines.pos + k + 1, f"motion line has {len(tokens)} values, expected {n_channels}"
                )
            try:
                [float(t) for t in tokens]
            except ValueError:
                raise lines.fail(lines.pos + k + 1, f"motion line has a non-number: {row[:60]!r}") from None
        raise BvhError(f"{source}:{first_row_line}: motion data are not {n_frames} x {n_channels} numbers")
    motion = motion.reshape(n_frames, n_channels)

    out = []
    for j in joints:
        if j["offset"] is None:
            raise BvhError(f"{source}:{j['line']}: joint {j['name']!r} has no OFFSET")
        out.append(
            BvhJoint(j["name"], j["parent"], j["offset"], j["channels"], j["start"], j["end_site"], j["line"])
        )
    names = [j.name for j in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise BvhError(f"{source}: joint names must be unique, repeated: {dupes}")
    return BvhFile(source, tuple(out), frame_time_s, motion)
