"""The prior must see simulation and mocap alike: features from forward kinematics of a
clip and from MuJoCo set to the same poses agree."""
import numpy as np
import pytest

from core.character.humanoid import humanoid
from core.motion.deepmimic import load_deepmimic
from core.motion.features import feature_layout, motion_windows
from core.sim.replay import replay_windows


@pytest.mark.parametrize("clip", ["walk", "run", "cartwheel", "backflip", "crawl"])
def test_mocap_and_mujoco_features_agree(shared_data, clip):
    spec = humanoid()
    m = load_deepmimic(shared_data / "motions/deepmimic/motions" / f"humanoid3d_{clip}.txt").resampled(30.0)
    W = 10
    sim = replay_windows(spec, m, window=W)
    mocap = motion_windows(m, spec)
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
