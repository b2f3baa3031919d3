"""Motion-quality metrics on real clips, and on motions broken on purpose (tests that can fail)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from core.character.humanoid import humanoid
from core.eval.motion_quality import (joint_limit_violations, motion_kinematics, motion_quality,
                                      window_quality)
from core.geom import quat
from core.motion.features import motion_windows

ROOT = Path(__file__).resolve().parent.parent
DATASETS = ROOT / "resources" / "datasets"


@pytest.fixture(scope="module")
def walk(shared_data):
    from core.motion.library import load_library

    return load_library(DATASETS / "clip_walk.toml").clips[0].motion


@pytest.fixture(scope="module")
def spec():
    return humanoid()


def _finite_small(q: dict) -> None:
    flat = {k: v for k, v in q.items() if k != "per_joint"}
    assert all(np.isfinite(v) for v in flat.values()), flat
    assert 0.3 < q["contact_fraction"] <= 1.0, q      # a walk has a planted foot most of the time
    assert q["skate_speed"] < 0.5, q                  # m/s
    assert q["foot_pen_max"] < 0.03 and q["body_pen_max"] < 0.03, q
    assert q["limit_violation_fraction"] < 0.02, q


def test_real_clip_and_its_windows_are_plausible(walk, spec):
    _finite_small(motion_quality(walk, spec))
    wq = window_quality(motion_windows(walk, spec), spec)
    _finite_small(wq)
    assert set(wq["per_joint"]) >= {"right_knee", "left_shoulder"}


def test_lowering_the_root_increases_penetration(walk, spec):
    base = motion_quality(walk, spec)
    for dz in (0.05, 0.15):
        pos = walk.root_pos.copy()
        pos[:, 2] -= dz
        low = replace(walk, root_pos=pos)
        q = motion_quality(low, spec)
        assert q["foot_pen_max"] > base["foot_pen_max"] + dz - 0.01, (dz, q)
        assert q["foot_pen_mean"] > base["foot_pen_mean"] + 0.5 * dz, (dz, q)
        assert q["body_pen_max"] >= q["foot_pen_max"]
        wq = window_quality(motion_windows(low, spec), spec)  # the same through feature windows
        assert wq["foot_pen_mean"] > base["foot_pen_mean"] + 0.5 * dz, (dz, wq)


def test_sliding_planted_feet_increases_skating(walk, spec):
    base = motion_quality(walk, spec)
    t = np.arange(walk.num_frames) / walk.fps
    # Drag the character sideways at 1 m/s on top of its walk: a planted foot now slides at ~1 m/s.
    pos = walk.root_pos.copy()
    pos[:, 1] += 1.0 * t
    slid = motion_quality(replace(walk, root_pos=pos), spec)
    assert slid["skate_speed"] > base["skate_speed"] + 0.6, (base, slid)
    assert abs(slid["contact_fraction"] - base["contact_fraction"]) < 0.05  # heights are unchanged
    wq = window_quality(motion_windows(replace(walk, root_pos=pos), spec), spec)
    assert wq["skate_speed"] > base["skate_speed"] + 0.6, wq


def test_knee_bent_backwards_is_a_limit_violation(walk, spec):
    j = [i for i, jt in enumerate(spec.joints) if jt.name == "right_knee"][0]
    axis = np.asarray(spec.joints[j].axis)
    jr = walk.joint_rot.copy()
    jr[:, j] = quat.from_axis_angle(axis, np.full(walk.num_frames, -0.5))  # knee range is [0, 3.14]
    bad = replace(walk, joint_rot=jr)
    base = joint_limit_violations(spec, motion_kinematics(walk, spec))
    q = joint_limit_violations(spec, motion_kinematics(bad, spec))
    dofs = sum({"ball": 3, "hinge": 1}.get(jt.kind, 0) for jt in spec.joints)
    assert q["per_joint"]["right_knee"] == 1.0 and base["per_joint"]["right_knee"] == 0.0
    assert q["limit_violation_fraction"] >= base["limit_violation_fraction"] + 1.0 / dofs - 1e-9
    assert q["limit_excess_max"] == pytest.approx(0.5, abs=1e-6)
    # Windows are judged on their raw rotations, not on the hinge-projected poses.
    wq = window_quality(motion_windows(bad, spec), spec)
    assert wq["per_joint"]["right_knee"] == 1.0


def test_bad_windows_rejected(spec):
    with pytest.raises(ValueError, match=r"\(N, 10, 114\)"):
        window_quality(np.zeros((3, 10, 100)), spec)
    with pytest.raises(ValueError, match="NaN"):
        window_quality(np.full((1, 10, 114), np.nan), spec)
