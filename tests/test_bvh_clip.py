"""Tests of the BVH data model (core/motion/bvh_clip.py) on clips read by the parser: the real
corpora (joint names, channels, frame rate, world axes), and the maths on synthetic files
(forward kinematics, End Sites, rest pose, intrinsic channel order, position channels,
several roots and deep chains).  Parser errors and fuzzing are in tests/test_bvh.py."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.motion.bvh import load_bvh, parse_bvh
from core.motion.bvh_clip import BvhClip, rest_global_positions
from core.paths import data_dir

# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def _mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of (w, x, y, z) quaternions, via scipy (an independent reference)."""
    q = np.asarray(q)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]]).as_matrix()


def _rx(a):
    a = np.deg2rad(a)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    a = np.deg2rad(a)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    a = np.deg2rad(a)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


_AXIS_MAT = {"X": _rx, "Y": _ry, "Z": _rz}


def _corpus(sub: str, pattern: str = "*.bvh"):
    # the ``data`` marker makes conftest skip (fail under CI) without the corpus; this check
    # keeps the test skipping cleanly if run without that conftest
    d = data_dir()
    if d is None:
        pytest.skip("shared motion data not found (set SMP_DATA_DIR or place ../shared/data)")
    return sorted((d / sub).glob(pattern))


# --------------------------------------------------------------------------------------
# real data
# --------------------------------------------------------------------------------------

BANDAI_NAMES = (
    "joint_Root", "Hips", "Spine", "Chest", "Neck", "Head",
    "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
    "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
    "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L",
    "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R",
)
CMU_NAMES = (
    "Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
    "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1",
    "LThumb",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase",
    "RightHandIndex1", "RThumb",
)
# cmu_01_01 names the index-finger joints LFingers / RFingers instead
CMU_FINGER_ALIASES = {"LeftHandIndex1": "LFingers", "RightHandIndex1": "RFingers"}


@pytest.mark.data
def test_bandai_namco_corpus_parses():
    files = _corpus("motions/bandai_namco/data")
    assert len(files) == 45
    for f in files:
        clip = load_bvh(f)
        sk = clip.skeleton
        # 22 joints counting joint_Root (21 under it, as the corpus README counts them)
        assert sk.names == BANDAI_NAMES, f.name
        assert sk.parents[0] == -1 and sk.parents.count(-1) == 1
        assert all(len(c) == 6 for c in sk.channels)
        assert clip.frames.shape == (clip.num_frames, 132)
        assert clip.fps == pytest.approx(30.0, rel=1e-4)
        assert clip.duration == pytest.approx(clip.num_frames / 30.0, rel=1e-4)
        assert set(sk.end_sites) == {sk.index(n) for n in
                                     ("Head", "Hand_L", "Hand_R", "Toes_L", "Toes_R")}
    # world frame: Y up (head well above the toes), centimetres (head ~1.2-1.6 m high),
    # character's left on +X, walking towards +Z
    pos, rot = clip.global_transforms()
    assert np.isfinite(pos).all() and np.allclose(np.linalg.norm(rot, axis=-1), 1.0)
    head, toe = pos[:, sk.index("Head"), 1], pos[:, sk.index("Toes_L"), 1]
    assert 100 < np.median(head - toe) < 170
    left = pos[:, sk.index("UpperLeg_L")] - pos[:, sk.index("UpperLeg_R")]
    assert np.median(left[:, 0]) > 5
    hips = pos[:, sk.index("Hips")]
    assert hips[-1, 2] - hips[0, 2] > 50


@pytest.mark.data
def test_cmu_corpus_parses():
    files = _corpus("motions/cmu")
    assert len(files) == 3
    for f in files:
        clip = load_bvh(f)
        sk = clip.skeleton
        assert sk.names in (CMU_NAMES,
                            tuple(CMU_FINGER_ALIASES.get(n, n) for n in CMU_NAMES)), f.name
        assert sk.num_joints == 31 and sk.names[0] == "Hips"
        assert sk.channels[0] == ("Xposition", "Yposition", "Zposition",
                                  "Zrotation", "Yrotation", "Xrotation")
        assert all(c == ("Zrotation", "Yrotation", "Xrotation") for c in sk.channels[1:])
        assert clip.frames.shape[1] == 6 + 3 * 30
        assert clip.fps == pytest.approx(120.0, rel=1e-4)
        pos, _ = clip.global_transforms()
        assert np.isfinite(pos).all()
    # rest pose (a T-pose): Y up, left on +X, toes towards +Z
    rest = rest_global_positions(sk)
    assert rest[sk.index("LeftUpLeg"), 0] > 0 > rest[sk.index("RightUpLeg"), 0]
    assert rest[sk.index("Head"), 1] > 0 > rest[sk.index("LeftFoot"), 1]
    assert sk.end_sites[sk.index("LeftToeBase")][2] > 0


# --------------------------------------------------------------------------------------
# maths on synthetic files
# --------------------------------------------------------------------------------------


def _two_joint(root_channels: str, child_channels: str, row: str, child_offset="2 0 0",
               end_site=True) -> BvhClip:
    n_root = len(root_channels.split())
    n_child = len(child_channels.split())
    end = "\n    End Site\n    {\n      OFFSET 0 1 0\n    }" if end_site else ""
    text = f"""HIERARCHY
ROOT A
{{
  OFFSET 10 20 30
  CHANNELS {n_root} {root_channels}
  JOINT B
  {{
    OFFSET {child_offset}
    CHANNELS {n_child} {child_channels}{end}
  }}
}}
MOTION
Frames: 1
Frame Time: 0.01
{row}
"""
    return parse_bvh(text, "two.bvh")


def test_two_joint_global_positions_by_hand():
    # root at (1,2,3) turned +90 deg about Z; child offset (2,0,0) turned +90 about X
    clip = _two_joint("Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                      "Zrotation Xrotation Yrotation", "1 2 3 90 0 0 0 90 0")
    pos, rot = clip.global_transforms()
    assert pos.shape == (1, 2, 3) and rot.shape == (1, 2, 4)
    np.testing.assert_allclose(pos[0, 0], [1, 2, 3], atol=1e-12)  # position replaces OFFSET
    # Rz(90) maps +X to +Y: child at root + (0, 2, 0)
    np.testing.assert_allclose(pos[0, 1], [1, 4, 3], atol=1e-12)
    np.testing.assert_allclose(_mat(rot[0, 0]), _rz(90), atol=1e-12)
    np.testing.assert_allclose(_mat(rot[0, 1]), _rz(90) @ _rx(90), atol=1e-12)
    # End Site (0,1,0) of B: Rz90 Rx90 (0,1,0) = Rz90 (0,0,1) = (0,0,1)
    ends = clip.end_site_positions()
    np.testing.assert_allclose(ends[1][0], [1, 4, 4], atol=1e-12)
    # local translations: root from channels, child from OFFSET
    np.testing.assert_allclose(clip.local_translations()[0], [[1, 2, 3], [2, 0, 0]])
    # zero-rotation rest pose sums OFFSETs (root OFFSET, not channels)
    np.testing.assert_allclose(rest_global_positions(clip.skeleton), [[10, 20, 30], [12, 20, 30]])
    assert clip.skeleton.end_sites[1].tolist() == [0, 1, 0]


def test_chain_matches_matrix_composition():
    rng = np.random.default_rng(0)
    a = rng.uniform(-180, 180, size=6)
    clip = _two_joint("Xposition Yposition Zposition Zrotation Xrotation Yrotation",
                      "Yrotation Zrotation Xrotation",
                      "0.5 -1 2 " + " ".join(f"{v:.10f}" for v in a), child_offset="1 2 3")
    r0 = _rz(a[0]) @ _rx(a[1]) @ _ry(a[2])
    r1 = _ry(a[3]) @ _rz(a[4]) @ _rx(a[5])
    pos, rot = clip.global_transforms()
    np.testing.assert_allclose(_mat(rot[0, 1]), r0 @ r1, atol=1e-9)
    np.testing.assert_allclose(pos[0, 1], np.array([0.5, -1, 2]) + r0 @ [1, 2, 3], atol=1e-9)


@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YXZ", "ZYX", "XZY", "YZX"])
def test_channel_order_is_intrinsic_in_listed_order(order):
    angles = (30.0, -50.0, 70.0)  # value of the first, second, third listed channel
    chans = " ".join(f"{ax}rotation" for ax in order)
    clip = _two_joint(chans, "Zrotation", " ".join(map(str, angles)) + " 0")
    q = clip.local_rotations()[0, 0]
    expected = np.eye(3)
    for ax, v in zip(order, angles):
        expected = expected @ _AXIS_MAT[ax](v)
    np.testing.assert_allclose(_mat(q), expected, atol=1e-12)
    # scipy's upper-case (intrinsic) sequence agrees
    np.testing.assert_allclose(
        _mat(q), Rotation.from_euler(order, angles, degrees=True).as_matrix(), atol=1e-12)


def test_zxy_and_xyz_give_different_rotations():
    row = "30 -50 70 0"
    q_zxy = _two_joint("Zrotation Xrotation Yrotation", "Zrotation", row).local_rotations()
    q_xyz = _two_joint("Xrotation Yrotation Zrotation", "Zrotation", row).local_rotations()
    np.testing.assert_allclose(_mat(q_zxy[0, 0]), _rz(30) @ _rx(-50) @ _ry(70), atol=1e-12)
    np.testing.assert_allclose(_mat(q_xyz[0, 0]), _rx(30) @ _ry(-50) @ _rz(70), atol=1e-12)
    assert not np.allclose(_mat(q_zxy[0, 0]), _mat(q_xyz[0, 0]))


def test_positions_after_rotations_partial_positions_and_zero_channels():
    text = """HIERARCHY
ROOT R
{
  OFFSET 0 0 0
  CHANNELS 6 Zrotation Xrotation Yrotation Xposition Yposition Zposition
  JOINT Mid
  {
    OFFSET 1 1 1
    CHANNELS 0
    JOINT Tip
    {
      OFFSET 5 6 7
      CHANNELS 2 Yposition Xrotation
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
90 0 0 4 5 6 -9 0
0 0 0 0 0 0 3 180
"""
    clip = parse_bvh(text, "order.bvh")
    assert clip.skeleton.channels[1] == ()
    assert clip.skeleton.channel_starts == (0, 6, 6)
    assert clip.fps == 2.0 and clip.num_frames == 2 and clip.duration == 1.0
    lt = clip.local_translations()
    np.testing.assert_allclose(lt[0], [[4, 5, 6], [1, 1, 1], [5, -9, 7]])
    np.testing.assert_allclose(lt[1], [[0, 0, 0], [1, 1, 1], [5, 3, 7]])
    pos, rot = clip.global_transforms()
    # frame 0: root Rz(90) at (4,5,6); Mid = root + Rz90 (1,1,1) = (4-1, 5+1, 6+1)
    np.testing.assert_allclose(pos[0, 1], [3, 6, 7], atol=1e-12)
    np.testing.assert_allclose(pos[0, 2], [3, 6, 7] + _rz(90) @ [5, -9, 7], atol=1e-12)
    np.testing.assert_allclose(_mat(rot[1, 2]), _rx(180), atol=1e-12)


def test_multiple_roots_deep_chain_and_lenient_syntax():
    # braces on the keyword line, lower-case keywords, CRLF, BOM, blank lines, a second ROOT
    depth = 200
    body = []
    for i in range(depth):
        body.append(f"{'ROOT' if i == 0 else 'joint'} j{i} {{\r\n offset 0 1 0\r\n "
                    f"channels 1 zrotation\r\n")
    body.append("}\r\n" * depth)
    text = ("\ufeffHIERARCHY\r\n" + "".join(body)
            + "ROOT other\r\n{\r\n OFFSET 5 0 0\r\n CHANNELS 3 Xposition Yposition Zposition\r\n}"
            + "\r\nMOTION\r\n\r\nFrames:\t1\r\nFrame Time:\t0.01\r\n\r\n"
            + " ".join(["10"] * depth) + " 7 8 9\r\n\r\n")
    clip = parse_bvh(text, "deep.bvh")
    sk = clip.skeleton
    assert sk.num_joints == depth + 1
    assert sk.parents[:3] == (-1, 0, 1) and sk.parents[-1] == -1
    assert sk.channels[0] == ("Zrotation",)
    pos, _ = clip.global_transforms()
    # 200 links of length 1, each turned 10 deg more about Z: a closed polygon-ish arc
    ang = np.deg2rad(10 * np.arange(1, depth + 1))
    expected = np.array([-np.sin(ang[:-1]).sum(), np.cos(ang[:-1]).sum(), 0.0])
    np.testing.assert_allclose(pos[0, 0], [0, 1, 0])
    np.testing.assert_allclose(pos[0, depth - 1] - pos[0, 0], expected, atol=1e-9)
    np.testing.assert_allclose(pos[0, depth], [7, 8, 9])
