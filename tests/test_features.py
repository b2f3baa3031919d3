"""The prior must see simulation and mocap alike: features from forward kinematics of a
clip and from MuJoCo set to the same poses agree."""
import numpy as np
import pytest

from core.character.humanoid import humanoid
from core.motion.deepmimic import load_deepmimic
from core.motion.features import feature_layout, motion_windows
from core.sim.replay import replay_windows


@pytest.mark.parametrize("clip,frame", [("walk", "heading"), ("run", "heading"), ("cartwheel", "heading"),
                                        ("backflip", "heading"), ("crawl", "heading"), ("backflip", "world")])
def test_mocap_and_mujoco_features_agree(shared_data, clip, frame):
    spec = humanoid()
    m = load_deepmimic(shared_data / "motions/deepmimic/motions" / f"humanoid3d_{clip}.txt").resampled(30.0)
    W = 10
    sim = replay_windows(spec, m, window=W, frame=frame)
    mocap = motion_windows(m, spec, frame=frame)
    assert sim.shape == mocap.shape == (m.num_frames - W + 1, W, feature_layout(spec).per_frame)
    np.testing.assert_allclose(sim, mocap, atol=1e-5)


def test_feature_layout_is_complete_and_named():
    spec = humanoid()
    layout = feature_layout(spec)
    assert layout.per_frame == 3 + 6 + 14 * 6 + 5 * 3 + 3 + 3 == 114
    covered = np.zeros(layout.per_frame, dtype=int)
    for name, s, k in layout.blocks:
        if name not in ("joint_rot", "key_pos"):
            covered[s:s + k] += 1
    assert (covered == 1).all()
    upper = layout.group_mask(spec, ["upper"])
    lower = layout.group_mask(spec, ["lower"])
    assert not (upper & lower).any()
    assert (upper | lower).all()


def test_features_are_heading_invariant(shared_data):
    """Turning the whole clip about the vertical axis leaves its features unchanged."""
    from dataclasses import replace
    from core.geom import quat

    spec = humanoid()
    m = load_deepmimic(shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt")
    turn = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(1.1))
    turned = replace(m, root_pos=quat.rotate(turn, m.root_pos) + np.array([3.0, -2.0, 0.0]),
                     root_rot=quat.mul(np.broadcast_to(turn, m.root_rot.shape), m.root_rot))
    np.testing.assert_allclose(motion_windows(turned, spec), motion_windows(m, spec), atol=1e-9)


def test_world_frame_keeps_world_axes(shared_data):
    """World-frame features: turning the clip turns its vectors and root rotation with it, leaves the
    joints and heights alone, and a move along the floor changes nothing (positions stay relative to
    the last root)."""
    from dataclasses import replace
    from core.geom import quat

    spec = humanoid()
    layout = feature_layout(spec, frame="world")
    m = load_deepmimic(shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt")
    turn = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(1.1))
    turned = replace(m, root_pos=quat.rotate(turn, m.root_pos) + np.array([3.0, -2.0, 0.0]),
                     root_rot=quat.mul(np.broadcast_to(turn, m.root_rot.shape), m.root_rot))
    a, b = motion_windows(m, spec, frame="world"), motion_windows(turned, spec, frame="world")
    np.testing.assert_allclose(b[..., layout.slice("joint_rot")], a[..., layout.slice("joint_rot")], atol=1e-9)
    np.testing.assert_allclose(b[..., layout.slice("root_pos").start + 2], a[..., layout.slice("root_pos").start + 2],
                               atol=1e-9)
    xy = lambda w: np.concatenate([w[..., :2], np.zeros(w.shape[:-1] + (1,))], -1)  # noqa: E731
    rp = layout.slice("root_pos")
    np.testing.assert_allclose(xy(b[..., rp]), quat.rotate(turn, xy(a[..., rp])), atol=1e-7)
    kb, ka = (w[..., layout.slice("key_pos")].reshape(w.shape[:2] + (-1, 3)) for w in (b, a))
    np.testing.assert_allclose(kb, quat.rotate(turn, ka), atol=1e-7)
    for name in ("root_vel", "root_ang"):
        np.testing.assert_allclose(b[..., layout.slice(name)], quat.rotate(turn, a[..., layout.slice(name)]), atol=1e-7)
    assert np.abs(b[..., layout.slice("root_rot")] - a[..., layout.slice("root_rot")]).max() > 0.5
    shifted = replace(m, root_pos=m.root_pos + np.array([3.0, -2.0, 0.0]))
    np.testing.assert_allclose(motion_windows(shifted, spec, frame="world"), a, atol=1e-9)


def test_backflip_has_no_steady_heading(shared_data):
    """Why single-clip imitation uses world axes: through the backflip's vertical pelvis the heading
    frame turns, so the same frame's key-body vectors differ between two windows that hold it; in
    world axes a frame's vectors are the same in every window."""
    spec = humanoid()
    layout = feature_layout(spec)
    m = load_deepmimic(shared_data / "motions/deepmimic/motions/humanoid3d_backflip.txt").resampled(30.0)
    keys = layout.slice("key_pos")

    def drift(frame):  # frame k as the last of window k and the second last of window k+1
        w = motion_windows(m, spec, frame=frame)
        return np.abs(w[1:, -2, keys] - w[:-1, -1, keys]).max()

    assert drift("heading") > 0.3
    assert drift("world") < 1e-9


def test_layout_frame_round_trip_and_checks():
    from core.errors import ConfigError, MismatchError
    from core.motion.features import FeatureLayout

    spec = humanoid()
    world = feature_layout(spec, frame="world")
    assert FeatureLayout.from_dict(world.to_dict()) == world
    old = world.to_dict()
    del old["frame"]  # a checkpoint written before feature frames existed
    assert FeatureLayout.from_dict(old) == feature_layout(spec)
    with pytest.raises(MismatchError, match="frame"):
        world.check_matches(feature_layout(spec))
    with pytest.raises(ConfigError, match='frame must be "heading" or "world"'):
        feature_layout(spec, frame="local")
    with pytest.raises(ConfigError, match="frame"):
        FeatureLayout.from_dict({**world.to_dict(), "frame": 3})
