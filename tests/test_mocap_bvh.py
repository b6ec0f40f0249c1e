"""BVH parser: formats (gz, CRLF, tabs, End Site, channel orders), errors with line numbers, FK oracle."""

from __future__ import annotations

import gzip

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from edge.mocap.bvh import BvhError, parse_bvh, read_bvh, read_text
from edge.paths import shared_data_dir

SMALL = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Chest
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Xrotation Zrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
\tJOINT Leg
\t{
\t\tOFFSET 2 -1 0
\t\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -8 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.0166667
1 2 3 10 20 30 40 50 60 2 -1 0.5 5 15 25
0 0 0 0 0 0 0 0 0 2 -1 0 0 0 0
"""


def test_parse_small_hierarchy_and_channels() -> None:
    bvh = parse_bvh(SMALL)
    assert bvh.names == ("Hips", "Chest", "Leg")
    assert [j.parent for j in bvh.joints] == [-1, 0, 0]
    assert [j.channel_start for j in bvh.joints] == [0, 6, 9]
    np.testing.assert_allclose(bvh.joints[1].end_site, [0, 5, 0])
    assert bvh.n_frames == 2 and bvh.frame_time_s == pytest.approx(1 / 60, rel=1e-4)


def test_fk_matches_scipy_euler_oracle() -> None:
    bvh = parse_bvh(SMALL)
    pos, rot = bvh.forward_kinematics()
    r_root = Rotation.from_euler("ZXY", [10, 20, 30], degrees=True).as_matrix()
    r_chest = r_root @ Rotation.from_euler("XZY", [40, 50, 60], degrees=True).as_matrix()
    r_leg = r_root @ Rotation.from_euler("YXZ", [5, 15, 25], degrees=True).as_matrix()
    np.testing.assert_allclose(rot[0, 1], r_chest, atol=1e-12)
    np.testing.assert_allclose(rot[0, 2], r_leg, atol=1e-12)
    np.testing.assert_allclose(pos[0, 0], [1, 2, 3])
    np.testing.assert_allclose(pos[0, 1], [1, 2, 3] + r_root @ [0, 10, 0], atol=1e-12)
    # 6-channel child: its position channels replace the OFFSET (2, -1, 0.5 instead of 2, -1, 0).
    np.testing.assert_allclose(pos[0, 2], [1, 2, 3] + r_root @ [2, -1, 0.5], atol=1e-12)
    np.testing.assert_allclose(pos[1], bvh.rest_positions(), atol=1e-12)


def test_crlf_gzip_and_plain_give_the_same_file(tmp_path) -> None:
    plain, crlf, packed = tmp_path / "a.bvh", tmp_path / "b.bvh", tmp_path / "c.bvh.gz"
    plain.write_text(SMALL)
    crlf.write_bytes(SMALL.replace("\n", "\r\n").encode())
    packed.write_bytes(gzip.compress(SMALL.replace("\n", "\r\n").encode()))
    ref = read_bvh(plain)
    for other in (read_bvh(crlf), read_bvh(packed)):
        assert other.names == ref.names
        np.testing.assert_array_equal(other.motion, ref.motion)


@pytest.mark.parametrize(
    ("broken", "needle"),
    [
        (SMALL.replace("OFFSET 0 10 0", "OFFSET 0 10"), ":8: expected 'OFFSET x y z'"),
        (SMALL.replace("CHANNELS 3 Xrotation", "CHANNELS 4 Xrotation"), ":9: CHANNELS says 4"),
        (SMALL.replace("Zrotation Yrotation\n", "Wrotation Yrotation\n"), ":9: unknown channel 'Wrotation'"),
        (SMALL.replace("Frames: 2", "Frames: 3"), "Frames: 3 but only 2 motion lines"),
        (
            SMALL.replace("0 0 0 0 0 0 0 0 0 2 -1 0 0 0 0", "0 0 0"),
            ":29: motion line has 3 values, expected 15",
        ),
        (
            SMALL.replace("\t\t\tOFFSET 0 -8 0\n\t\t}\n\t}\n}", "\t\t\tOFFSET 0 -8 0\n\t\t}\n\t}\n"),
            "expected",
        ),
    ],
)
def test_malformed_files_name_the_line(broken: str, needle: str) -> None:
    with pytest.raises(BvhError) as info:
        parse_bvh(broken, "x.bvh")
    assert needle in str(info.value), str(info.value)


def test_real_files_of_each_format_parse() -> None:
    mocap = shared_data_dir() / "mocap"
    daz = read_bvh(mocap / "cmu_daz_acrnn" / "60" / "60_10.bvh.gz")  # gzip + CRLF
    assert "\r" not in read_text(mocap / "cmu_daz_acrnn" / "60" / "60_10.bvh.gz")[:2000]
    assert len(daz.joints) == 43 and daz.joints[daz.index("lShin")].channels == (
        "Zrotation",
        "Xrotation",
        "Yrotation",
    )
    mb = read_bvh(mocap / "cmu_mb" / "08" / "08_01.bvh")
    assert len(mb.joints) == 31 and mb.motion.shape == (mb.n_frames, 96)
    # Hahne's frame 0 T-pose: LeftUpLeg Zrotation -21 deg (README).
    assert mb.motion[0, mb.joints[mb.index("LeftUpLeg")].channel_start] == pytest.approx(-21.0)
