"""The SMP reward and recipes on a tiny randomly initialised prior (hand-checkable)."""
import json

import numpy as np
import pytest
import torch

from core.character.humanoid import humanoid
from core.diffusion.denoiser import Denoiser, DenoiserConfig
from core.diffusion.prior import Prior
from core.diffusion.schedule import NoiseSchedule
from core.errors import ConfigError, DataError
from core.motion.features import FeatureNormalizer, feature_layout
from core.prior import recipe as R
from core.prior.reward import PAPER_TIMESTEPS, SMPReward, ensemble_timesteps

STYLES = ["happy", "sad"]


@pytest.fixture(scope="module")
def tiny_prior():
    torch.manual_seed(0)
    spec = humanoid()
    layout = feature_layout(spec)
    cfg = DenoiserConfig(width=32, layers=1, heads=2, mlp_ratio=2, num_styles=len(STYLES), time_channels=32)
    net = Denoiser(cfg).eval()
    rng = np.random.default_rng(0)
    norm = FeatureNormalizer(mean=rng.normal(size=114) * 0.1, std=np.full(114, 0.5))
    return Prior(denoiser=net, normalizer=norm, layout=layout, schedule=NoiseSchedule(50), styles=list(STYLES))


def _windows(n=16, seed=1):
    return np.random.default_rng(seed).normal(size=(n, 10, 114))


def test_paper_timesteps():
    assert ensemble_timesteps(50) == PAPER_TIMESTEPS == (22, 15, 8)


def test_reward_matches_hand_computation(tiny_prior):
    x = _windows()
    rew = SMPReward(tiny_prior, seed=3, loss_scale=6.0)
    rew.mu = np.array([0.5, 1.0, 2.0])
    rew.count = 10.0
    out = rew(x, update=False)
    # Redo it by hand with the same noise stream.
    g = torch.Generator().manual_seed(3)
    x0 = (torch.as_tensor(x, dtype=torch.float32) - torch.as_tensor(tiny_prior.normalizer.mean, dtype=torch.float32)) \
        / torch.as_tensor(tiny_prior.normalizer.std, dtype=torch.float32)
    B = x0.shape[0]
    xs = x0.repeat(3, 1, 1)
    t = torch.tensor([22, 15, 8]).repeat_interleave(B)
    eps = torch.randn(xs.shape, generator=g)
    abar = tiny_prior.schedule.alphas_cumprod[t].view(-1, 1, 1).float()
    x_t = abar.sqrt() * xs + (1 - abar).sqrt() * eps
    with torch.no_grad():
        eps_hat = tiny_prior.denoiser(x_t, t, torch.full((3 * B,), len(STYLES)))
    L = (eps_hat - eps).pow(2).mean(dim=(1, 2)).view(3, B).T.numpy()
    expected = np.exp(-6.0 * (L / rew.mu).mean(axis=1))
    np.testing.assert_allclose(out.losses, L, rtol=1e-5)
    np.testing.assert_allclose(out.rewards, expected, rtol=1e-5)
    assert np.all((out.rewards >= 0) & (out.rewards <= 1))


def test_running_mean_uses_previous_statistics(tiny_prior):
    rew = SMPReward(tiny_prior, seed=0)
    first = rew(_windows(8))
    np.testing.assert_allclose(first.normalized, first.losses)  # mu starts at 1
    np.testing.assert_allclose(rew.mu, first.losses.mean(axis=0))
    rew2 = SMPReward(tiny_prior, seed=0, normalizer_samples=4)
    rew2(_windows(8))
    frozen = rew2.mu.copy()
    rew2(_windows(8, seed=5))
    np.testing.assert_array_equal(rew2.mu, frozen)


def test_same_seed_same_rewards(tiny_prior):
    a = SMPReward(tiny_prior, seed=7)(_windows()).rewards
    b = SMPReward(tiny_prior, seed=7)(_windows()).rewards
    c = SMPReward(tiny_prior, seed=8)(_windows()).rewards
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_cfg_weights(tiny_prior):
    x = torch.randn(4, 10, 114)
    t = torch.full((4,), 15)
    net = tiny_prior.denoiser
    with torch.no_grad():
        e_c = net(x, t, torch.zeros(4, dtype=torch.long))
        e_0 = net(x, t, torch.full((4,), 2))
        w0 = tiny_prior.eps_fn("happy", 0.0)(x, t)
        w1 = tiny_prior.eps_fn("happy", 1.0)(x, t)
        w2 = tiny_prior.eps_fn("happy", 2.0)(x, t)
    torch.testing.assert_close(w0, e_0, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(w1, e_c, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(w2, e_0 + 2 * (e_c - e_0), atol=1e-5, rtol=1e-5)


def test_masked_composition_takes_each_channel_from_its_part(tiny_prior):
    spec = humanoid()
    layout = tiny_prior.layout
    part = R.masked([(["upper"], R.style("happy")), (["lower"], R.style("sad"))])
    fn = R.compile_recipe(part, tiny_prior, spec)
    x = torch.randn(3, 10, 114)
    t = torch.full((3,), 8)
    with torch.no_grad():
        out = fn(x, t)
        happy = tiny_prior.eps_fn("happy")(x, t)
        sad = tiny_prior.eps_fn("sad")(x, t)
    up = torch.as_tensor(layout.group_mask(spec, ["upper"]))
    lo = torch.as_tensor(layout.group_mask(spec, ["lower"]))
    torch.testing.assert_close(out[..., up], happy[..., up])
    torch.testing.assert_close(out[..., lo], sad[..., lo])


def test_recipe_json_round_trip(tmp_path):
    rec = R.Recipe(prior="priors/styles", name="aeroplane-highknees",
                   root=R.masked([(["upper"], R.style("happy", 1.5)), (["lower"], R.style("sad"))]))
    rec.save(tmp_path / "r.json")
    back = R.Recipe.load(tmp_path / "r.json")
    assert back == rec and back.content_hash() == rec.content_hash()
    assert json.loads(rec.to_json())["format"] == "smp-recipe"


def test_bad_recipes(tiny_prior, tmp_path):
    spec = humanoid()
    with pytest.raises(ConfigError, match="known styles: happy, sad"):
        R.compile_recipe(R.style("angry"), tiny_prior, spec)
    for w in (float("nan"), -1.0, 100.0):
        with pytest.raises(DataError, match="cfg_weight"):
            R.compile_recipe(R.style("happy", w), tiny_prior, spec)
    with pytest.raises(ConfigError, match="unknown body group"):
        R.compile_recipe(R.masked([(["tail"], R.uncond())], rest=R.uncond()), tiny_prior, spec)
    with pytest.raises(ConfigError, match="cover"):
        R.compile_recipe(R.masked([(["upper"], R.uncond())]), tiny_prior, spec)
    with pytest.raises(ConfigError, match="overlaps"):
        R.compile_recipe(R.masked([(["upper"], R.uncond()), (["spine"], R.uncond())], rest=R.uncond()),
                         tiny_prior, spec)
    p = tmp_path / "bad.json"
    p.write_text('{"format": "smp-recipe", "version": 1, "prior": "x", "root": {"kind": "magic"}}')
    with pytest.raises(DataError, match="bad.json"):
        R.Recipe.load(p)
    with pytest.raises(ConfigError, match=r"shape \(batch, 10, 114\)"):
        SMPReward(tiny_prior)(np.zeros((4, 9, 114)))


def test_memory_stays_flat_over_many_calls(tiny_prior):
    import resource

    rew = SMPReward(tiny_prior, seed=0, chunk=64)
    x = _windows(32)
    for _ in range(20):
        rew(x)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for _ in range(100):
        rew(x)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert after - before < 50_000  # kB: no growth beyond allocator noise
