"""BVH retargeting onto the humanoid, on the real Bandai Namco and CMU clips."""
import numpy as np
import pytest

from core.character.humanoid import humanoid
from core.errors import DataError
from core.geom import quat
from core.motion.bvh import load_bvh, parse_bvh
from core.motion.retarget import RetargetMap, _UP_AXES, find_map, retarget_clip, retarget_file


def _bvh_files(root):
    files = sorted((root / "motions/bandai_namco/data").glob("*.bvh")) + sorted((root / "motions/cmu").glob("*.bvh"))
    return files


def test_corpus_has_the_expected_clips(shared_data):
    files = _bvh_files(shared_data)
    assert sum("bandai" in str(f) for f in files) == 45
    assert sum("cmu" in str(f) for f in files) == 3


def _planted_low_foot(m, spec):
    bp, _ = m.body_states(spec)
    h = m.foot_heights(spec)
    low = np.argmin(h, axis=1)
    sp = np.linalg.norm(np.diff(bp[:, spec.foot_indices, :2], axis=0), axis=-1) * m.fps
    sp = np.concatenate([sp, sp[-1:]])[np.arange(m.num_frames), low]
    return h.min(axis=1), sp < 0.5


def _common_ancestor(skel, a, b):
    def chain(j):
        out = []
        while j >= 0:
            out.append(j)
            j = skel.parents[j]
        return out
    ca = chain(skel.names.index(a))
    return next(j for j in chain(skel.names.index(b)) if j in ca)


def test_all_bvh_clips_retarget_cleanly(shared_data):
    spec = humanoid()
    for f in _bvh_files(shared_data):
        clip = load_bvh(f)
        rmap = find_map(None, clip.skeleton.names, f)
        m = retarget_clip(clip, rmap, spec)
        assert np.isfinite(m.joint_rot).all() and np.isfinite(m.root_pos).all(), f.name
        low, planted = _planted_low_foot(m, spec)
        assert low.min() >= -0.05, f.name  # nothing sinks into the floor
        assert planted.sum() >= 3, f.name
        on_equipment = "playground" in f.name  # CMU 01_14 climbs playground bars: no floor there
        assert on_equipment or np.all(low[planted] <= 0.05), f"{f.name}: planted foot {low[planted].max():.3f} m above the floor"
        if "walk" in f.name:
            assert np.all(low <= 0.05), f"{f.name}: a walk keeps a foot within 5 cm of the floor"
        # Root path length matches the source's hips path after scaling, within 10%.
        gpos, _ = clip.global_transforms()
        pelvis = _common_ancestor(clip.skeleton, rmap.joints["left_hip"], rmap.joints["right_hip"])
        hips = (gpos[:, pelvis] @ _UP_AXES[rmap.up_axis].T) * m.meta["scale"]
        src_len = np.linalg.norm(np.diff(hips[:, :2], axis=0), axis=1).sum()
        our_len = np.linalg.norm(np.diff(m.root_pos[:, :2], axis=0), axis=1).sum()
        assert abs(our_len - src_len) <= 0.1 * src_len, f"{f.name}: {our_len:.2f} vs {src_len:.2f} m"
        # The character faces where it travels (left and right are not swapped).
        travel = m.root_pos[-1, :2] - m.root_pos[0, :2]
        if np.linalg.norm(travel) > 1.0 and "playground" not in f.name:
            facing = np.median(quat.heading(m.root_rot))
            d = quat.wrap_angle(np.arctan2(travel[1], travel[0]) - facing)
            assert abs(d) < np.radians(30), f"{f.name}: faces {np.degrees(d):.0f} deg off its path"


def test_hinges_stay_in_their_ranges(shared_data):
    spec = humanoid()
    m = retarget_file(shared_data / "motions/bandai_namco/data/dataset-1_run_normal_001.bvh", spec)
    for j, joint in enumerate(spec.joints):
        if joint.kind == "hinge":
            ang = quat.wrap_angle(quat.twist_angle(m.joint_rot[:, j], joint.axis))
            lo, hi = joint.limits[0]
            assert np.all(ang >= lo - 0.05) and np.all(ang <= hi + 0.05), joint.name


def test_map_missing_a_joint_is_a_clear_error(shared_data, tmp_path):
    bvh = shared_data / "motions/cmu/cmu_02_01_walk.bvh"
    clip = load_bvh(bvh)
    rmap = find_map("bandai_namco", (), bvh)
    with pytest.raises(DataError) as e:
        retarget_clip(clip, rmap)
    msg = str(e.value)
    assert "cmu_02_01_walk.bvh" in msg and "UpperLeg_L" in msg and "bandai_namco" in msg


def test_bad_map_files(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('up_axis = "y"\n[joints]\nleft_hip = "A"\n')
    with pytest.raises(DataError, match="missing"):
        RetargetMap.load(p)
    p.write_text("[joints\n")
    with pytest.raises(DataError, match="m.toml"):
        RetargetMap.load(p)
    with pytest.raises(DataError, match="unknown retarget map"):
        find_map("nosuchmap", (), tmp_path / "x.bvh")


def test_unknown_skeleton_needs_a_map(tmp_path):
    text = ("HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
            " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.033\n0 0 0 0 0 0\n")
    p = tmp_path / "odd.bvh"
    p.write_text(text)
    clip = parse_bvh(text, str(p))
    with pytest.raises(DataError, match="no bundled retarget map"):
        find_map(None, clip.skeleton.names, p)
