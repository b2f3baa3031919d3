"""Tests of the BVH parser (core/motion/bvh.py): text decoding, every malformed-input error,
and a fuzz test that only DataError ever escapes.  The clip maths (transforms, channel
orders) and the real corpora are tested in tests/test_bvh_clip.py."""
from __future__ import annotations

import re
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.errors import DataError
from core.motion.bvh import (
    MAX_DEPTH,
    BvhClip,
    BvhSkeleton,
    load_bvh,
    parse_bvh,
)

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


# --------------------------------------------------------------------------------------
# decoding
# --------------------------------------------------------------------------------------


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
