"""AMP baselines: the discriminator learns to tell mocap from other motion; frozen means frozen."""
import numpy as np
import pytest

from core.character.humanoid import humanoid
from core.errors import ConfigError, DataError
from core.motion.deepmimic import load_deepmimic
from core.motion.features import motion_windows
from core.prior.amp import AMPReward


@pytest.fixture(scope="module")
def windows(shared_data):
    spec = humanoid()
    dm = shared_data / "motions/deepmimic/motions"
    walk = motion_windows(load_deepmimic(dm / "humanoid3d_walk.txt"), spec)
    crawl = motion_windows(load_deepmimic(dm / "humanoid3d_crawl.txt"), spec)
    return walk, crawl


def test_discriminator_learns_and_rewards_the_demo(windows):
    walk, crawl = windows
    amp = AMPReward(walk, hidden=(64, 32), minibatch=64, seed=0)
    before = amp(walk).rewards.mean() - amp(crawl).rewards.mean()
    for _ in range(15):
        stats = amp.update(crawl)
    after_walk, after_crawl = amp(walk).rewards, amp(crawl).rewards
    assert np.isfinite(stats["amp_loss"])
    assert after_walk.mean() > after_crawl.mean() + 0.3
    assert after_walk.mean() - after_crawl.mean() > before
    assert np.all(after_walk >= 0)


def test_frozen_discriminator_never_changes(windows, tmp_path):
    walk, crawl = windows
    amp = AMPReward(walk, hidden=(32,), minibatch=64, seed=0)
    for _ in range(5):
        amp.update(crawl)
    amp.save(tmp_path / "d.safetensors")
    frozen = AMPReward(walk, hidden=(32,), minibatch=64, seed=1)
    frozen.load(tmp_path / "d.safetensors", frozen=True)
    r0 = frozen(crawl).rewards
    assert frozen.update(crawl) == {}
    np.testing.assert_array_equal(frozen(crawl).rewards, r0)
    np.testing.assert_allclose(r0, amp(crawl).rewards, rtol=1e-5)


def test_bad_amp_input(windows, tmp_path):
    walk, _ = windows
    with pytest.raises(ConfigError, match="frames"):
        AMPReward(walk, frames=20)
    amp = AMPReward(walk, hidden=(8,))
    with pytest.raises(ConfigError, match="shape"):
        amp(np.zeros((3, 4, 114)))
    (tmp_path / "x.safetensors").write_bytes(b"garbage")
    with pytest.raises(DataError, match="x.safetensors"):
        amp.load(tmp_path / "x.safetensors")
