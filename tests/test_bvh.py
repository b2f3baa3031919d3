"""Tests of the BVH parser (core/motion/bvh.py): real corpora, maths, channel orders,
every malformed-input error, and a fuzz test that only DataError ever escapes."""
from __future__ import annotations

import re
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from core.errors import DataError
from core.motion.bvh import (
    MAX_DEPTH,
    BvhClip,
    BvhSkeleton,
    load_bvh,
    parse_bvh,
    rest_global_positions,
)
from core.paths import data_dir

# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------

# A small valid file; the line numbers below are asserted by test_valid_template_lines.
VALID = """\
HIERARCHY
ROOT Hips
{
  OFFSET 0.0 0.0 0.0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0.0 10.0 0.0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0.0 5.0 0.0
    }
  }
  JOINT Leg
  {
    OFFSET 1 -2 0
    CHANNELS 3 Xrotation Yrotation Zrotation
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0 1 2 3
1 90 0 90 0 0 10 0 0 1 2 3
"""
N_CH = 12
L_CHEST, L_CHEST_OFFSET, L_CHEST_CHANNELS, L_END_SITE, L_END_OFFSET = 6, 8, 9, 10, 12
L_LEG, L_ROOT_CLOSE, L_MOTION, L_FRAMES, L_FRAME_TIME, L_F1, L_F2 = 15, 20, 21, 22, 23, 24, 25


def _lines() -> list[str]:
    return VALID.split("\n")


def _set_line(n: int, text: str) -> str:
    lines = _lines()
    lines[n - 1] = text
    return "\n".join(lines)


def _del_line(n: int) -> str:
    lines = _lines()
    del lines[n - 1]
    return "\n".join(lines)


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


def test_latin1_names_and_arrays_are_read_only(tmp_path):
    p = tmp_path / "latin.bvh"
    p.write_bytes(VALID.replace("Chest", "Br\xfcst").encode("latin-1"))
    clip = load_bvh(p)
    assert clip.skeleton.names[1] == "Br\u00fcst"
    assert clip.source == str(p)
    with pytest.raises(ValueError):
        clip.frames[0, 0] = 1.0
    with pytest.raises(ValueError):
        clip.skeleton.offsets[0, 0] = 1.0


# --------------------------------------------------------------------------------------
# errors: every one a DataError naming the file, the line (or frame) and the problem
# --------------------------------------------------------------------------------------

_DEEP = ("HIERARCHY\n" + "".join(f"{'ROOT' if i == 0 else 'JOINT'} j{i}\n{{\nOFFSET 0 1 0\n"
                                  "CHANNELS 1 Xrotation\n" for i in range(MAX_DEPTH + 50)))

BAD_CASES = {
    # id: (text, [substrings the message must contain])
    "no_hierarchy": (VALID.replace("HIERARCHY\n", "", 1), ["line 1", "HIERARCHY"]),
    "junk_first": ("hello\n" + VALID, ["line 1", "HIERARCHY"]),
    "empty": ("", ["line 1", "empty"]),
    "only_motion": ("MOTION\nFrames: 1\nFrame Time: 0.1\n0\n", ["line 1", "HIERARCHY"]),
    "no_motion": (VALID[: VALID.index("MOTION")], [f"line {L_ROOT_CLOSE}", "missing MOTION"]),
    "no_root": ("HIERARCHY\nMOTION\nFrames: 1\n", ["line 2", "no ROOT"]),
    "missing_close_brace": (_del_line(14), [f"line {L_MOTION - 1}", "unbalanced braces",
                                            "'Hips' opened at line 2 is not closed"]),
    "extra_close_brace": (_set_line(L_ROOT_CLOSE, "}\n}"),
                          [f"line {L_ROOT_CLOSE + 1}", "unbalanced braces"]),
    "missing_open_brace": (_del_line(7), ["line 7", "expected '{' to open JOINT 'Chest'"]),
    "unknown_keyword": (_set_line(L_CHEST_OFFSET, "    OFFSETT 0 10 0"),
                        [f"line {L_CHEST_OFFSET}", "unknown keyword 'OFFSETT'"]),
    "unknown_keyword_top": (_set_line(L_ROOT_CLOSE, "}\nFOO"),
                            [f"line {L_ROOT_CLOSE + 1}", "unknown keyword 'FOO'"]),
    "offset_two_values": (_set_line(L_CHEST_OFFSET, "OFFSET 0 10"),
                          [f"line {L_CHEST_OFFSET}", "OFFSET needs 3 numbers, got 2"]),
    "offset_four_values": (_set_line(L_CHEST_OFFSET, "OFFSET 0 10 0 1"),
                           [f"line {L_CHEST_OFFSET}", "got 4"]),
    "offset_not_number": (_set_line(L_CHEST_OFFSET, "OFFSET 0 ten 0"),
                          [f"line {L_CHEST_OFFSET}", "'ten'", "not a number"]),
    "offset_nan": (_set_line(L_CHEST_OFFSET, "OFFSET 0 nan 0"),
                   [f"line {L_CHEST_OFFSET}", "not finite"]),
    "offset_overflow": (_set_line(L_CHEST_OFFSET, "OFFSET 0 1e999 0"),
                        [f"line {L_CHEST_OFFSET}", "infinity"]),
    "offset_missing": (_del_line(L_CHEST_OFFSET), ["line 13", "'Chest' (line 6) has no OFFSET"]),
    "end_site_no_offset": (_del_line(L_END_OFFSET),
                           [f"line {L_END_OFFSET}", "End Site opened at line 10 has no OFFSET"]),
    "channels_count_mismatch": (_set_line(L_CHEST_CHANNELS, "CHANNELS 3 Zrotation Xrotation"),
                                [f"line {L_CHEST_CHANNELS}", "declares 3 channels but lists 2"]),
    "channels_unknown_name": (_set_line(L_CHEST_CHANNELS,
                                        "CHANNELS 3 Zrotation Wrotation Yrotation"),
                              [f"line {L_CHEST_CHANNELS}", "unknown channel name 'Wrotation'"]),
    "channels_count_7": (_set_line(5, "CHANNELS 7 Xposition Yposition Zposition Zrotation "
                                      "Xrotation Yrotation Xrotation"),
                         ["line 5", "out of range"]),
    "channels_count_negative": (_set_line(L_CHEST_CHANNELS,
                                          "CHANNELS -3 Zrotation Xrotation Yrotation"),
                                [f"line {L_CHEST_CHANNELS}", "not an integer from 0 to 6"]),
    "channels_count_text": (_set_line(L_CHEST_CHANNELS, "CHANNELS Zrotation"),
                            [f"line {L_CHEST_CHANNELS}", "not an integer from 0 to 6"]),
    "channels_duplicate": (_set_line(L_CHEST_CHANNELS, "CHANNELS 3 Zrotation Xrotation Zrotation"),
                           [f"line {L_CHEST_CHANNELS}", "listed twice"]),
    "channels_twice": (_set_line(L_CHEST_CHANNELS, "CHANNELS 0\nCHANNELS 0"),
                       [f"line {L_CHEST_CHANNELS + 1}", "more than one CHANNELS"]),
    "duplicate_joint": (VALID.replace("JOINT Leg", "JOINT Chest"),
                        [f"line {L_LEG}", "duplicate joint name 'Chest'",
                         f"first defined at line {L_CHEST}"]),
    "root_inside_joint": (_set_line(L_LEG, "ROOT Leg"), [f"line {L_LEG}", "ROOT inside"]),
    "end_site_typo": (_set_line(L_END_SITE, "End Sight"), [f"line {L_END_SITE}", "End Site"]),
    "too_deep": (_DEEP, [f"line {4 * MAX_DEPTH + 2}", f"deeper than {MAX_DEPTH}"]),
    "frames_missing": (_del_line(L_FRAMES), [f"line {L_FRAMES}", "expected 'Frames: <count>'"]),
    "frames_negative": (_set_line(L_FRAMES, "Frames: -2"),
                        [f"line {L_FRAMES}", "not a non-negative integer"]),
    "frames_text": (_set_line(L_FRAMES, "Frames: two"),
                    [f"line {L_FRAMES}", "not a non-negative integer"]),
    "frames_float": (_set_line(L_FRAMES, "Frames: 2.0"),
                     [f"line {L_FRAMES}", "not a non-negative integer"]),
    "frames_zero": (_set_line(L_FRAMES, "Frames: 0"), [f"line {L_FRAMES}", "no frames"]),
    "frames_zero_no_lines": (VALID[: VALID.index("Frames")] + "Frames: 0\nFrame Time: 0.1\n",
                             [f"line {L_FRAMES}", "no frames"]),
    "frames_huge": (_set_line(L_FRAMES, "Frames: 1000000000000"),
                    [f"line {L_F2}", "truncated", "1000000000000", "only 2"]),
    "frames_absurd": (_set_line(L_FRAMES, "Frames: " + "9" * 40),
                      [f"line {L_FRAMES}", "implausibly large"]),
    "frame_time_missing": (_del_line(L_FRAME_TIME),
                           [f"line {L_FRAME_TIME}", "expected 'Frame Time: <seconds>'"]),
    "frame_time_empty": (_set_line(L_FRAME_TIME, "Frame Time:"),
                         [f"line {L_FRAME_TIME}", "no value"]),
    "frame_time_zero": (_set_line(L_FRAME_TIME, "Frame Time: 0"),
                        [f"line {L_FRAME_TIME}", "positive"]),
    "frame_time_negative": (_set_line(L_FRAME_TIME, "Frame Time: -0.1"),
                            [f"line {L_FRAME_TIME}", "positive"]),
    "frame_time_nan": (_set_line(L_FRAME_TIME, "Frame Time: nan"),
                       [f"line {L_FRAME_TIME}", "not finite"]),
    "frame_time_inf": (_set_line(L_FRAME_TIME, "Frame Time: inf"),
                       [f"line {L_FRAME_TIME}", "not finite"]),
    "frame_time_text": (_set_line(L_FRAME_TIME, "Frame Time: fast"),
                        [f"line {L_FRAME_TIME}", "not a number"]),
    "frame_too_few_values": (_set_line(L_F2, "1 90 0 90 0 0 10 0 0 1 2"),
                             [f"line {L_F2}", "frame 2", f"expected {N_CH}, got {N_CH - 1}"]),
    "frame_too_many_values": (_set_line(L_F1, "0 90 0 0 0 0 0 0 0 1 2 3 4"),
                              [f"line {L_F1}", "frame 1", f"expected {N_CH}, got {N_CH + 1}"]),
    "frame_not_number": (_set_line(L_F2, "1 90 0 90 0 x 10 0 0 1 2 3"),
                         [f"line {L_F2}", "frame 2", "'x'", "Hips.Yrotation", "not a number"]),
    "frame_nan": (_set_line(L_F2, "1 90 0 90 0 0 10 nan 0 1 2 3"),
                  [f"line {L_F2}", "frame 2", "Chest.Xrotation", "not finite"]),
    "frame_inf": (_set_line(L_F1, "0 90 0 0 0 0 0 0 0 1 2 -inf"),
                  [f"line {L_F1}", "frame 1", "Leg.Zrotation", "not finite"]),
    "frame_overflow": (_set_line(L_F1, "0 90 0 0 0 0 0 0 0 1 2 1e400"),
                       [f"line {L_F1}", "frame 1", "not finite"]),
    "truncated": (_del_line(L_F2), [f"line {L_F1}", "truncated", "only 1"]),
    "truncated_mid_line": (VALID[: VALID.rindex("10 0 0")],
                           [f"line {L_F2}", "frame 2", "got 6"]),
    "extra_frame_lines": (VALID + "1 90 0 90 0 0 10 0 0 1 2 3\n",
                          [f"line {L_F2 + 1}", "3 frame lines", "frame 3"]),
    "no_channels": ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 1\n"
                    "Frame Time: 0.1\n\n", ["line 8", "no channels"]),
}


def test_valid_template_lines():
    lines = _lines()
    assert lines[L_CHEST - 1].strip() == "JOINT Chest"
    assert lines[L_CHEST_OFFSET - 1].strip().startswith("OFFSET")
    assert lines[L_CHEST_CHANNELS - 1].strip().startswith("CHANNELS 3")
    assert lines[L_END_SITE - 1].strip() == "End Site"
    assert lines[L_END_OFFSET - 1].strip() == "OFFSET 0.0 5.0 0.0"
    assert lines[L_LEG - 1].strip() == "JOINT Leg"
    assert lines[L_ROOT_CLOSE - 1] == "}" and lines[L_MOTION - 1] == "MOTION"
    assert lines[L_FRAMES - 1].startswith("Frames")
    assert lines[L_FRAME_TIME - 1].startswith("Frame Time")
    assert lines[L_F2 - 1].startswith("1 90") and lines[L_F2] == ""
    clip = parse_bvh(VALID, "valid.bvh")
    assert clip.skeleton.names == ("Hips", "Chest", "Leg")
    assert clip.skeleton.parents == (-1, 0, 0)
    assert clip.frames.shape == (2, N_CH)


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_raises_data_error(case, tmp_path):
    text, needles = BAD_CASES[case]
    p = tmp_path / f"bad_{case}.bvh"
    p.write_text(text, encoding="utf-8")
    t0 = time.perf_counter()
    with pytest.raises(DataError) as info:
        load_bvh(p)
    assert time.perf_counter() - t0 < 2.0
    msg = str(info.value)
    assert p.name in msg, msg
    assert info.value.source == str(p)
    for needle in needles:
        assert needle in msg, f"{needle!r} not in {msg!r}"
    assert re.search(r"line \d+|frame \d+", msg), msg
    # parse_bvh names its source the same way
    with pytest.raises(DataError, match=re.escape("mem.bvh")):
        parse_bvh(text, "mem.bvh")


def test_file_level_errors(tmp_path):
    with pytest.raises(DataError, match="nope.bvh.*not found"):
        load_bvh(tmp_path / "nope.bvh")
    with pytest.raises(DataError, match="is a directory"):
        load_bvh(tmp_path)
    p = tmp_path / "binary.bvh"
    p.write_bytes(b"HIERARCHY\nROOT a\n\x00\x01\x02\xff")
    with pytest.raises(DataError, match=r"binary.bvh, line 3: not a text file"):
        load_bvh(p)
    with pytest.raises(DataError, match="expected BVH text"):
        parse_bvh(b"HIERARCHY", "b.bvh")  # type: ignore[arg-type]


def test_huge_declared_frames_is_refused_fast():
    t0 = time.perf_counter()
    for n in (10**12, 10**15 - 1):
        with pytest.raises(DataError, match="truncated"):
            parse_bvh(_set_line(L_FRAMES, f"Frames: {n}"), "big.bvh")
    with pytest.raises(DataError, match="line 2"):
        parse_bvh("HIERARCHY\n" + "{" * 1_000_000, "braces.bvh")
    with pytest.raises(DataError, match="deeper than"):
        parse_bvh("HIERARCHY\nROOT a {\nOFFSET 0 0 0\n"
                  + "".join(f"JOINT b{i} {{\n" for i in range(100_000)), "d.bvh")
    assert time.perf_counter() - t0 < 3.0


# --------------------------------------------------------------------------------------
# fuzz: mutate a valid file; parsing either succeeds or raises DataError
# --------------------------------------------------------------------------------------

_ATOMS = ["{", "}", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION",
          "HIERARCHY", "Frames:", "Frame", "Time:", "nan", "inf", "-inf", "1e999", "-1", "0",
          "7", "6", "3", "2.5", "Xrotation", "xposition", "Wrotation", "\n", "\t", " ", "\r",
          "\u00e9", "\u2028", "\x00", "\x0b", "1.5e", "+", ".", "9" * 30, "\ufeff", "Hips"]

_mutation = st.one_of(
    st.tuples(st.just("del_line"), st.integers(0, 10**6)),
    st.tuples(st.just("dup_line"), st.integers(0, 10**6)),
    st.tuples(st.just("swap_lines"), st.integers(0, 10**6), st.integers(0, 10**6)),
    st.tuples(st.just("del_token"), st.integers(0, 10**6)),
    st.tuples(st.just("dup_token"), st.integers(0, 10**6)),
    st.tuples(st.just("replace_token"), st.integers(0, 10**6), st.sampled_from(_ATOMS)),
    st.tuples(st.just("insert"), st.integers(0, 10**6), st.sampled_from(_ATOMS)),
    st.tuples(st.just("replace_text"), st.integers(0, 10**6), st.text(max_size=6)),
    st.tuples(st.just("truncate"), st.integers(0, 10**6)),
)


def _apply(text: str, op: tuple) -> str:
    kind = op[0]
    if kind in ("del_line", "dup_line", "swap_lines"):
        lines = text.split("\n")
        i = op[1] % len(lines)
        if kind == "del_line":
            del lines[i]
        elif kind == "dup_line":
            lines.insert(i, lines[i])
        else:
            j = op[2] % len(lines)
            lines[i], lines[j] = lines[j], lines[i]
        return "\n".join(lines)
    if kind in ("del_token", "dup_token", "replace_token", "replace_text"):
        toks = re.split(r"(\s+)", text)
        i = op[1] % len(toks)
        if kind == "del_token":
            del toks[i]
        elif kind == "dup_token":
            toks.insert(i, toks[i])
        else:
            toks[i] = op[2]
        return "".join(toks)
    if kind == "insert":
        i = op[1] % (len(text) + 1)
        return text[:i] + op[2] + text[i:]
    return text[: op[1] % (len(text) + 1)]  # truncate


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_mutation, min_size=1, max_size=4))
def test_fuzz_mutations_only_raise_data_error(ops):
    text = VALID
    for op in ops:
        text = _apply(text, op)
    t0 = time.perf_counter()
    try:
        clip = parse_bvh(text, "fuzz.bvh")
    except DataError as e:
        assert str(e).startswith("fuzz.bvh"), str(e)
        assert re.search(r"line \d+", str(e)), str(e)
    else:
        assert isinstance(clip, BvhClip) and isinstance(clip.skeleton, BvhSkeleton)
        pos, rot = clip.global_transforms()
        assert pos.shape == (clip.num_frames, clip.skeleton.num_joints, 3)
        assert rot.shape == (clip.num_frames, clip.skeleton.num_joints, 4)
        assert clip.num_frames >= 1 and np.isfinite(clip.frames).all()
    assert time.perf_counter() - t0 < 0.5


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.binary(max_size=200))
def test_fuzz_random_bytes_only_raise_data_error(tmp_path_factory, data):
    p = tmp_path_factory.getbasetemp() / "rand.bvh"
    p.write_bytes(b"HIERARCHY\nROOT a\n{\n" + data)
    try:
        load_bvh(p)
    except DataError as e:
        assert "rand.bvh" in str(e)
