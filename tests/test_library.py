"""MotionLibrary: dataset files (TOML and YAML), weights, labels, mirroring, offset copies, clear errors."""
import numpy as np
import pytest

from core.errors import DataError
from core.motion.library import load_library


def test_toml_and_yaml_datasets(shared_data, tmp_path):
    toml = tmp_path / "ds.toml"
    toml.write_text('name = "mix"\n'
                    '[[clips]]\nfile = "data:motions/deepmimic/motions/humanoid3d_walk.txt"\nweight = 3\n'
                    'content = "walk"\nmirror = true\n'
                    '[[clips]]\nfile = "data:motions/bandai_namco/data/dataset-1_walk_happy_001.bvh"\n'
                    'map = "bandai_namco"\nstyle = "happy"\ncontent = "walk"\n')
    lib = load_library(toml)
    assert lib.name == "mix" and len(lib.clips) == 3  # the walk and its mirror image, plus the BVH
    np.testing.assert_allclose(lib.weights, np.array([3, 3, 1]) / 7)
    assert lib.styles == ["happy"]
    x, clip_ids, style_ids = lib.windows()
    assert x.shape[1:] == (10, 114) and len(x) == len(clip_ids) == len(style_ids)
    assert set(style_ids[clip_ids == 2]) == {0} and set(style_ids[clip_ids == 0]) == {-1}
    idx, t = lib.sample(np.random.default_rng(0), 1000)
    assert np.all(t >= 0) and np.all(t <= np.array([lib.clips[i].motion.duration for i in idx]))
    assert abs(np.mean(idx == 2) - 1 / 7) < 0.05

    yaml = tmp_path / "ds.yaml"
    yaml.write_text("name: y\nclips:\n  - file: data:motions/deepmimic/motions/humanoid3d_run.txt\n    weight: 1\n")
    assert load_library(yaml).clips[0].motion.fps == 30.0


@pytest.mark.parametrize("text, needle", [
    ("clips = []", "non-empty"),
    ('[[clips]]\nfile = "x.txt"\nweight = -1\n', "weight"),
    ('[[clips]]\nfile = "x.txt"\ncolour = "red"\n', "colour"),
    ('bogus = 1\n[[clips]]\nfile = "x.txt"\n', "bogus"),
    ("[[clips]\n", "TOML"),
    ('[[clips]]\nfile = "missing.txt"\n', "not found"),
    ('[augment]\njoint_offset_deg = 90\n[[clips]]\nfile = "x.txt"\n', "joint_offset_deg"),
    ('[augment]\njoint_offset_deg = 5\ncopies = 0\n[[clips]]\nfile = "x.txt"\n', "copies"),
    ('[augment]\njoint_offset_deg = 5\ncopies = true\n[[clips]]\nfile = "x.txt"\n', "copies"),
    ('[augment]\njitter = 1\n[[clips]]\nfile = "x.txt"\n', "jitter"),
    ('augment = 3\n[[clips]]\nfile = "x.txt"\n', "augment"),
    ('[augment]\ncopies = 2\n[[clips]]\nfile = "x.txt"\n', "joint_offset_deg"),
    ('[augment]\nspeeds = [1.0]\n[[clips]]\nfile = "x.txt"\n', "speeds"),
    ('[augment]\nspeeds = [3.0]\n[[clips]]\nfile = "x.txt"\n', "speeds"),
    ('[augment]\nspeeds = 1.2\n[[clips]]\nfile = "x.txt"\n', "speeds"),
    ('[augment]\nspeeds = [true]\n[[clips]]\nfile = "x.txt"\n', "speeds"),
    ('[augment]\nspeeds = [2, 2.0]\n[[clips]]\nfile = "x.txt"\n', "distinct"),
])
def test_bad_dataset_files(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(DataError) as e:
        load_library(p)
    assert needle in str(e.value) and ("bad.toml" in str(e.value) or "missing.txt" in str(e.value))


def test_offset_copies_turn_each_ball_joint_by_one_constant_rotation(shared_data, tmp_path):
    from core.geom import quat

    ds = tmp_path / "ds.toml"
    ds.write_text('[augment]\njoint_offset_deg = 8.0\ncopies = 2\nseed = 3\n'
                  '[[clips]]\nfile = "data:motions/deepmimic/motions/humanoid3d_walk.txt"\nmirror = true\n')
    lib = load_library(ds)
    assert len(lib.clips) == 6  # the walk and its mirror, each with two offset copies
    assert [c.source.rsplit("#", 1)[-1] for c in lib.clips[2:]] == ["offset1", "offset2"] * 2
    walk, copy = lib.clips[0].motion, lib.clips[2].motion
    # The offset is one rotation per joint, the same in every frame: q_copy = q_walk * offset.
    delta = quat.mul(quat.conj(walk.joint_rot), copy.joint_rot)
    delta *= np.sign(delta[..., :1])  # q and -q are one rotation
    np.testing.assert_allclose(delta, np.broadcast_to(delta[:1], delta.shape), atol=1e-9)
    deg = np.rad2deg(quat.angle(delta[0]))
    hinge = np.array([j.kind == "hinge" for j in lib.spec.joints])
    ball = np.array([j.kind == "ball" for j in lib.spec.joints])
    assert np.all(deg[hinge] < 1e-6) and 2.0 < deg[ball].mean() < 30.0  # ~ 8 deg std per axis
    assert not np.allclose(lib.clips[2].motion.joint_rot, lib.clips[3].motion.joint_rot)  # copies differ
    # On the original's floor: a turned ankle moves the sole, and the copy is raised or lowered to match.
    for orig, c in ((lib.clips[0], lib.clips[2]), (lib.clips[1], lib.clips[5])):
        assert abs(c.motion.floor_height(lib.spec) - orig.motion.floor_height(lib.spec)) < 1e-3
    # A zero offset is the clip itself, height and all.
    from core.motion.library import offset_copies
    same = offset_copies(lib.clips[:1], lib.spec, 0.0, 1)[0].motion
    np.testing.assert_allclose(same.root_pos, walk.root_pos, atol=1e-9)
    np.testing.assert_allclose(same.joint_rot, walk.joint_rot, atol=1e-12)
    # Seeded: the same file gives the same copies.
    np.testing.assert_array_equal(load_library(ds).clips[2].motion.joint_rot, copy.joint_rot)


def test_speed_copies_play_each_clip_faster_and_slower(shared_data, tmp_path):
    ds = tmp_path / "ds.toml"
    ds.write_text('[augment]\nspeeds = [0.8, 1.25]\n'
                  '[[clips]]\nfile = "data:motions/deepmimic/motions/humanoid3d_walk.txt"\nmirror = true\n')
    lib = load_library(ds)
    assert len(lib.clips) == 6  # the walk and its mirror, each at two more speeds
    assert [c.source.rsplit("#", 1)[-1] for c in lib.clips[2:]] == ["speed0.8", "speed1.25"] * 2
    walk, slow, fast = lib.clips[0].motion, lib.clips[2].motion, lib.clips[3].motion
    assert slow.fps == fast.fps == 30.0
    assert abs(slow.duration - walk.duration / 0.8) < 1.5 / 30 and abs(fast.duration - walk.duration / 1.25) < 1.5 / 30
    # The same poses at other times: frame k of the fast copy is the walk at time 1.25 k / 30.
    k = np.arange(0, fast.num_frames, 7)
    _, _, jrot = walk.sample(1.25 * k / 30.0)
    np.testing.assert_allclose(np.abs(np.sum(fast.joint_rot[k] * jrot, axis=-1)), 1.0, atol=1e-9)
    # Velocities scale with the speed: the same distance covered in less time.
    v = [np.linalg.norm(m.root_velocity()[:, :2], axis=-1).mean() for m in (walk, slow, fast)]
    assert abs(v[1] / v[0] - 0.8) < 0.03 and abs(v[2] / v[0] - 1.25) < 0.03, v
    assert lib.clips[4].motion.root_pos[:, 1].mean() == pytest.approx(-lib.clips[2].motion.root_pos[:, 1].mean())
    # A copy too short for one window is refused, naming the dataset, the speed and the clip.
    ds.write_text('[augment]\nspeeds = [1.25]\n'
                  '[[clips]]\nfile = "data:motions/deepmimic/motions/humanoid3d_walk.txt"\nend = 12\n')
    with pytest.raises(DataError, match=r"ds.toml.*speed 1.25 leaves 9 frames of humanoid3d_walk.txt"):
        load_library(ds)
