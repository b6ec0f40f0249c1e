"""edge.output: the pose datagram, OSC and VMC, over real loopback UDP sockets and a real client process."""

from __future__ import annotations

import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle as PyOscBundle
from pythonosc.osc_message import OscMessage as PyOscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from scipy.spatial.transform import Rotation

from edge.body.fk import forward_kinematics
from edge.body.rotations import quat_to_matrix, random_rotation, rotation_angle_deg
from edge.body.shape import MEAN_BODY
from edge.body.skeleton import JOINT_NAMES, N_JOINTS, PARENTS
from edge.output import OutputError
from edge.output.osc import (
    TIMETAG_IMMEDIATELY,
    OscBundle,
    OscError,
    OscMessage,
    decode_packet,
    encode_bundle,
    encode_message,
    flatten_messages,
    timetag_from_unix_s,
    unix_s_from_timetag,
)
from edge.output.pose import PoseFlags, PoseFrame
from edge.output.udp import (
    POSE_DATAGRAM_BYTES,
    PoseDecodeError,
    UdpPoseSender,
    UdpSink,
    decode_pose,
    decode_pose_json,
    encode_pose,
    encode_pose_json,
)
from edge.output.vmc import (
    BONE_MAP,
    VmcSender,
    hips_rest_offset_m,
    pack_bundles,
    smpl_from_unity_pos,
    smpl_from_unity_quat,
    unity_from_smpl_pos,
    unity_from_smpl_quat,
    vmc_messages,
)

REPO = Path(__file__).resolve().parents[1]
F32_TOL = 1e-5


def _frame(rng: np.random.Generator, seq: int = 7, dropout: bool = False) -> PoseFrame:
    return PoseFrame(
        seq=seq,
        t_pose_s=12.25 + seq / 60,
        t_host_s=1000.5 + seq / 60,
        rot_local=random_rotation(rng, N_JOINTS),
        root_pos_m=rng.uniform(-3, 3, 3) + [0, 0.9, 0],
        root_vel_mps=rng.normal(0, 1, 3),
        contact=rng.uniform(0, 1, 2),
        confidence=float(rng.uniform(0, 1)),
        flags=PoseFlags.CAMERA_DROPOUT if dropout else PoseFlags.NONE,
        latency_ms=float(rng.uniform(5, 40)),
    )


def _assert_same(a: PoseFrame, b: PoseFrame, tol: float = F32_TOL) -> None:
    assert (a.seq, a.flags, a.camera_dropout) == (b.seq, b.flags, b.camera_dropout)
    assert a.t_pose_s == pytest.approx(b.t_pose_s, abs=1e-12)
    assert a.t_host_s == pytest.approx(b.t_host_s, abs=1e-12)
    for name in ("root_pos_m", "root_vel_mps", "contact", "rot_local"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=tol, err_msg=name)
    assert a.confidence == pytest.approx(b.confidence, abs=tol)
    assert a.latency_ms == pytest.approx(b.latency_ms, abs=1e-3)


def _receiver() -> tuple[socket.socket, str]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    return sock, f"127.0.0.1:{sock.getsockname()[1]}"


def _closed_port() -> str:
    """A loopback port nobody listens on (bound, then released)."""
    sock, address = _receiver()
    sock.close()
    return address


# ---- the pose datagram -------------------------------------------------------------------------------


def test_binary_round_trip_and_documented_layout():
    rng = np.random.default_rng(1)
    frame = _frame(rng, seq=2**40 + 3, dropout=True)
    data = encode_pose(frame)
    assert len(data) == POSE_DATAGRAM_BYTES == 456
    _assert_same(decode_pose(data), frame)
    # The offsets of the FORMAT.md table, read independently of the encoder's struct.
    assert data[0:4] == b"SIPO"
    assert struct.unpack_from("<HHQdd", data, 4) == (1, 1, frame.seq, frame.t_pose_s, frame.t_host_s)
    assert np.frombuffer(data, "<f4", 2, 32) == pytest.approx([frame.latency_ms, frame.confidence], abs=1e-4)
    np.testing.assert_allclose(np.frombuffer(data, "<f4", 2, 40), frame.contact, atol=1e-6)
    np.testing.assert_allclose(np.frombuffer(data, "<f4", 3, 48), frame.root_pos_m, atol=1e-6)
    np.testing.assert_allclose(np.frombuffer(data, "<f4", 3, 60), frame.root_vel_mps, atol=1e-6)
    quat = np.frombuffer(data, "<f4", 96, 72).reshape(24, 4)
    np.testing.assert_allclose(quat_to_matrix(quat), frame.rot_local, atol=1e-6)
    assert np.all(quat[:, 0] >= 0)


def test_format_md_quotes_the_example_client_and_the_layout():
    text = (REPO / "edge" / "output" / "FORMAT.md").read_text()
    quoted = text.split("```python\n", 1)[1].split("```\n", 1)[0]
    assert quoted == (REPO / "examples" / "udp_client.py").read_text()
    assert struct.calcsize("<4sHHQddff2f3f3f96f") == POSE_DATAGRAM_BYTES and "<4sHHQddff2f3f3f96f" in text


def test_json_round_trip():
    frame = _frame(np.random.default_rng(2))
    line = encode_pose_json(frame)
    assert line.endswith(b"\n") and line.count(b"\n") == 1
    _assert_same(decode_pose_json(line), frame, tol=1e-6)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d[:3], "too short"),
        (lambda d: b"XIPO" + d[4:], "bad magic"),
        (lambda d: d[:4] + struct.pack("<H", 2) + d[6:], "version 2"),
        (lambda d: d + b"\0\0\0\0", "460 bytes, expected 456"),
        (lambda d: d[:-4], "452 bytes"),
        (lambda d: d[:48] + struct.pack("<f", float("nan")) + d[52:], "non-finite"),
        (lambda d: d[:72] + bytes(16) + d[88:], "zero quaternion"),
    ],
)
def test_decode_refuses_bad_datagrams(mutate, match):
    data = encode_pose(_frame(np.random.default_rng(3)))
    with pytest.raises(PoseDecodeError, match=match):
        decode_pose(mutate(data))


def test_decode_json_refuses_bad_lines():
    good = encode_pose_json(_frame(np.random.default_rng(4)))
    for bad, match in [
        (b"{not json", "does not parse"),
        (b'{"format": "other"}', "not a 'sipose.pose'"),
        (good.replace(b'"version":1', b'"version":9'), "version 9"),
        (good.replace(b'"seq"', b'"sequence"'), "lacks"),
    ]:
        with pytest.raises(PoseDecodeError, match=match):
            decode_pose_json(bad)


def test_pose_frame_validates():
    rng = np.random.default_rng(5)
    good = _frame(rng)
    fields = {k: getattr(good, k) for k in good.__dataclass_fields__}
    for key, value, match in [
        ("rot_local", np.zeros((23, 3, 3)), "shape"),
        ("rot_local", np.tile(np.diag([1.0, 1.0, -1.0]), (24, 1, 1)), "not 24 rotation"),
        ("root_pos_m", [0.0, np.inf, 0.0], "non-finite"),
        ("seq", -1, "seq"),
        ("t_pose_s", "soon", "t_pose_s"),
    ]:
        with pytest.raises(OutputError, match=match):
            PoseFrame(**{**fields, key: value})
    # Unknown flag bits are dropped (a newer sender's bits mean nothing here).
    assert PoseFrame(**{**fields, "flags": 0x8001}).flags == PoseFlags.CAMERA_DROPOUT


def test_a_stamped_frame_changes_its_time_and_latency_only():
    """The pipeline stamps a frame after its checks (PoseFrame.stamped): those two fields change, as floats,
    the original stays as it was, and a non-finite stamp is refused."""
    good = _frame(np.random.default_rng(6))
    quat = good.quat_local_wxyz()
    stamped = good.stamped(np.float64(2000.25), 3)
    assert (stamped.t_host_s, stamped.latency_ms) == (2000.25, 3.0) and type(stamped.latency_ms) is float
    assert (good.t_host_s, good.latency_ms) != (2000.25, 3.0)
    for name in good.__dataclass_fields__:
        if name not in ("t_host_s", "latency_ms"):
            assert np.array_equal(getattr(stamped, name), getattr(good, name)), name
    assert stamped.quat_local_wxyz() is quat
    for bad in (np.nan, np.inf):
        with pytest.raises(OutputError, match="latency_ms must be finite"):
            good.stamped(1.0, bad)


@pytest.mark.parametrize("encoding", ["binary", "json"])
def test_sender_reaches_a_real_socket(encoding):
    rng = np.random.default_rng(7)
    frames = [_frame(rng, seq=i, dropout=i % 2 == 1) for i in range(5)]
    sock, address = _receiver()
    with sock, UdpPoseSender(address, encoding=encoding) as sender:
        assert all(sender.send(f) for f in frames)
        decode = decode_pose if encoding == "binary" else decode_pose_json
        for frame in frames:
            _assert_same(decode(sock.recv(65535)), frame, tol=1e-5)
        assert sender.stats.sent == 5 and sender.stats.dropped == 0


def test_no_listener_is_counted_not_raised():
    address = _closed_port()
    frame = _frame(np.random.default_rng(8))
    with UdpPoseSender(address) as sender:
        results = [sender.send(frame) for _ in range(20)]
    stats = sender.stats
    assert stats.refused >= 1, stats  # loopback reports the ICMP port-unreachable on the next send
    assert stats.sent + stats.dropped == 20 and results.count(True) == stats.sent
    assert "refused" in stats.last_error.lower()


def test_oversized_datagram_is_counted():
    sock, address = _receiver()
    with sock, UdpSink(address, max_datagram_bytes=100) as sink:
        assert not sink.send(bytes(101))
        assert sink.send(bytes(100))
        assert len(sock.recv(65535)) == 100
    assert (sink.stats.too_big, sink.stats.sent) == (1, 1)


@pytest.mark.parametrize(
    "address, match",
    [("localhost", "HOST:PORT"), ("127.0.0.1:70000", "outside"), ("no-such-host.invalid:9", "resolve")],
)
def test_bad_addresses_are_refused(address, match):
    with pytest.raises(OutputError, match=match):
        UdpPoseSender(address)


def test_example_client_prints_what_it_receives():
    rng = np.random.default_rng(9)
    frames = [_frame(rng, seq=100 + i, dropout=i == 1) for i in range(3)]
    proc = subprocess.Popen(
        [sys.executable, str(REPO / "examples" / "udp_client.py"), "--bind", "127.0.0.1:0", "--count", "3"]
        + ["--timeout", "10"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        first = proc.stdout.readline()
        assert first.startswith("listening on 127.0.0.1:"), first + proc.stderr.read()
        address = first.split()[-1]
        with UdpSink(address) as sink:
            sink.send(b"garbage!")
            sink.send(encode_pose(frames[0]))
            sink.send(encode_pose_json(frames[1]))
            sink.send(encode_pose(frames[2]))
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    lines = out.strip().splitlines()
    assert [line.split()[0] for line in lines] == ["seq=100", "seq=101", "seq=102"]
    x, y, z = frames[2].root_pos_m
    assert f"root_pos_m=({x:.3f},{y:.3f},{z:.3f})" in lines[2]
    assert "dropout=1" in lines[1] and "dropout=0" in lines[0]
    assert "skipped a datagram" in err and "bad magic" in err


# ---- OSC ---------------------------------------------------------------------------------------------


def test_osc_encoding_matches_the_spec_examples():
    # OSC 1.0 spec, "Examples": the bytes of two messages.
    msg = encode_message(OscMessage("/oscillator/4/frequency", (440.0,)))
    assert msg == b"/oscillator/4/frequency\0,f\0\0" + bytes.fromhex("43dc0000")
    msg = encode_message(OscMessage("/foo", (1000, -1, "hello", 1.234, 5.678)))
    expected = b"/foo\0\0\0\0,iisff\0\0" + bytes.fromhex("000003e8ffffffff") + b"hello\0\0\0"
    assert msg == expected + bytes.fromhex("3f9df3b640b5b22d")


def test_osc_round_trip_and_python_osc_agrees():
    inner = OscBundle(timetag_from_unix_s(1.7e9), (OscMessage("/a/b", ("x", 2)),))
    bundle = OscBundle(TIMETAG_IMMEDIATELY, (OscMessage("/s", ("héllo", 1.5, -7, b"\x01\x02\x03")), inner))
    data = encode_bundle(bundle)
    back = decode_packet(data)
    assert flatten_messages(back)[0].args[:3] == ("héllo", 1.5, -7)
    assert back == bundle
    assert unix_s_from_timetag(inner.timetag) == pytest.approx(1.7e9, abs=1e-6)
    # python-osc, an independent decoder and encoder.
    py = PyOscBundle(data)
    first = next(iter(py))
    assert (first.address, first.params) == ("/s", ["héllo", 1.5, -7, b"\x01\x02\x03"])
    builder = OscMessageBuilder("/VMC/Ext/T")
    builder.add_arg(2.5, "f")
    builder.add_arg("root", "s")
    builder.add_arg(42, "i")
    assert decode_packet(builder.build().dgram) == OscMessage("/VMC/Ext/T", (2.5, "root", 42))


@pytest.mark.parametrize(
    "data, match",
    [
        (b"/abc", "no NUL"),
        (b"/ab\0,x\0\0", "not one of"),
        (b"/ab\0,i\0\0", "needs 4 bytes"),
        (b"/ab\0,f\0\0" + bytes(8), "after its arguments"),
        (b"abc\0", "expected '/'"),
        (b"#bundle\0" + bytes(8) + struct.pack(">i", 6) + b"/ab\0\0\0", "multiple of 4"),
        (b"#bundle\0" + bytes(4), "time tag"),
    ],
)
def test_osc_decoder_refuses_malformed_packets(data, match):
    with pytest.raises(OscError, match=match):
        decode_packet(data)


def test_osc_refuses_deep_nesting_and_bad_args():
    packet = encode_message(OscMessage("/x"))
    for _ in range(20):
        packet = encode_bundle(OscBundle(1)) + struct.pack(">i", len(packet)) + packet
    with pytest.raises(OscError, match="nested deeper"):
        decode_packet(packet)
    for bad in (True, 2**31, object()):
        with pytest.raises(OscError):
            encode_message(OscMessage("/x", (bad,)))


# ---- VMC ---------------------------------------------------------------------------------------------


def test_unity_conversion_round_trip_and_mirror_oracle():
    rng = np.random.default_rng(10)
    rot = random_rotation(rng, 50)
    quat_wxyz = Rotation.from_matrix(rot).as_quat()[:, [3, 0, 1, 2]]
    quat_u = unity_from_smpl_quat(quat_wxyz)
    np.testing.assert_allclose(smpl_from_unity_quat(quat_u), quat_wxyz, atol=1e-15)
    # Unity rotates its (left-handed) coordinates with the ordinary quaternion formula on (x, y, z, w),
    # which is scipy's component order: the converted rotation must act on mirrored vectors as M R M.
    v = rng.normal(size=(50, 3))
    mirror = np.diag([-1.0, 1.0, 1.0])
    rotated_u = Rotation.from_quat(quat_u).apply(unity_from_smpl_pos(v))
    np.testing.assert_allclose(rotated_u, (mirror @ rot @ v[:, :, None])[..., 0], atol=1e-12)
    np.testing.assert_allclose(smpl_from_unity_pos(unity_from_smpl_pos(v)), v)
    # The body's left arm points +X here, -X in Unity: left stays left.
    assert unity_from_smpl_pos(MEAN_BODY.rest_positions_m()[JOINT_NAMES.index("L_Wrist")])[0] < 0


def test_bone_map_is_a_hierarchy_preserving_humanoid():
    unity_parent = {
        "LeftUpperLeg": "Hips", "RightUpperLeg": "Hips", "Spine": "Hips", "LeftLowerLeg": "LeftUpperLeg",
        "RightLowerLeg": "RightUpperLeg", "Chest": "Spine", "LeftFoot": "LeftLowerLeg",
        "RightFoot": "RightLowerLeg", "UpperChest": "Chest", "LeftToes": "LeftFoot", "RightToes": "RightFoot",
        "Neck": "UpperChest", "LeftShoulder": "UpperChest", "RightShoulder": "UpperChest", "Head": "Neck",
        "LeftUpperArm": "LeftShoulder", "RightUpperArm": "RightShoulder", "LeftLowerArm": "LeftUpperArm",
        "RightLowerArm": "RightUpperArm", "LeftHand": "LeftLowerArm", "RightHand": "RightLowerArm",
    }  # fmt: skip
    for joint, bone in BONE_MAP.items():
        j = JOINT_NAMES.index(joint)
        if j:
            assert BONE_MAP[JOINT_NAMES[PARENTS[j]]] == unity_parent[bone], joint


def _unity_fk(messages: list[OscMessage]) -> tuple[dict[str, np.ndarray], dict[str, Rotation]]:
    """World positions / rotations of each bone, composed as Unity composes transforms (scipy quaternions)."""
    root = next(m for m in messages if m.address == "/VMC/Ext/Root/Pos")
    assert root.args[0] == "root"
    local = {m.args[0]: m.args[1:] for m in messages if m.address == "/VMC/Ext/Bone/Pos"}
    parent_bone = {
        b: BONE_MAP[JOINT_NAMES[PARENTS[JOINT_NAMES.index(j)]]] for j, b in BONE_MAP.items() if j != "Pelvis"
    }
    pos, rot = {}, {}
    root_pos, root_rot = np.array(root.args[1:4]), Rotation.from_quat(root.args[4:8])
    for bone in BONE_MAP.values():  # parents first (joint order)
        p_parent, r_parent = (
            (root_pos, root_rot) if bone == "Hips" else (pos[parent_bone[bone]], rot[parent_bone[bone]])
        )
        pos[bone] = p_parent + r_parent.apply(local[bone][0:3])
        rot[bone] = r_parent * Rotation.from_quat(local[bone][3:7])
    return pos, rot


@pytest.mark.parametrize("root_mode", ["hips", "root"])
def test_vmc_over_udp_rebuilds_the_body(root_mode):
    rng = np.random.default_rng(11)
    frame = _frame(rng)
    sock, address = _receiver()
    with sock, VmcSender(address, root_mode=root_mode) as sender:
        assert sender.send(frame) == 2  # 25 messages, about 1.9 kB: split to fit one Ethernet frame each
        datagrams = [sock.recv(65535) for _ in range(2)]
    assert all(len(d) <= 1400 for d in datagrams)
    messages = [m for d in datagrams for m in flatten_messages(decode_packet(d))]
    py_messages = [PyOscMessage(m.dgram) for d in datagrams for m in PyOscBundle(d)]
    assert [(m.address, tuple(m.params)) for m in py_messages] == [(m.address, m.args) for m in messages]
    addresses = [m.address for m in messages]
    assert addresses[:3] == ["/VMC/Ext/OK", "/VMC/Ext/T", "/VMC/Ext/Root/Pos"]
    assert addresses[3:] == ["/VMC/Ext/Bone/Pos"] * len(BONE_MAP)
    assert messages[0].args == (1, 3, 0, 1) and messages[1].args[0] == pytest.approx(frame.t_pose_s)
    # Composing the received transforms as Unity does gives our FK, mirrored.
    pos_u, rot_u = _unity_fk(messages)
    pos_world_m, rot_world = forward_kinematics(frame.rot_local[None], MEAN_BODY, frame.root_pos_m[None])
    for joint, bone in BONE_MAP.items():
        j = JOINT_NAMES.index(joint)
        np.testing.assert_allclose(
            smpl_from_unity_pos(pos_u[bone]), pos_world_m[0, j], atol=1e-5, err_msg=bone
        )
        quat_wxyz = smpl_from_unity_quat(rot_u[bone].as_quat())
        assert rotation_angle_deg(quat_to_matrix(quat_wxyz), rot_world[0, j]) < 1e-3, bone


def test_vmc_root_mode_puts_a_standing_avatar_on_the_floor():
    frame = PoseFrame(
        seq=0, t_pose_s=0.0, t_host_s=0.0, rot_local=np.tile(np.eye(3), (24, 1, 1)),
        root_pos_m=[1.0, hips_rest_offset_m(MEAN_BODY)[1], 2.0], root_vel_mps=np.zeros(3),
        contact=[1.0, 1.0], confidence=1.0,
    )  # fmt: skip
    root = vmc_messages(frame, root_mode="root")[2]
    np.testing.assert_allclose(root.args[1:4], [-1.0, 0.0, 2.0], atol=1e-12)
    assert 0.8 < hips_rest_offset_m(MEAN_BODY)[1] < 1.1


def test_vmc_packing_and_no_listener():
    frame = _frame(np.random.default_rng(12))
    messages = vmc_messages(frame)
    one = pack_bundles(messages, 65507)
    assert len(one) == 1 and flatten_messages(decode_packet(one[0])) == [
        decode_packet(encode_message(m)) for m in messages
    ]
    small = pack_bundles(messages, 300)
    assert (
        all(len(b) <= 300 for b in small)
        and sum(len(flatten_messages(decode_packet(b))) for b in small) == 25
    )
    with VmcSender(_closed_port()) as sender:
        for _ in range(10):
            sender.send(frame)
    assert sender.stats.refused >= 1 and sender.stats.sent + sender.stats.dropped == 20
    with pytest.raises(OutputError, match="root_mode"):
        VmcSender(root_mode="feet")  # type: ignore[arg-type]
