"""Heat colouring: the prior's per-body residual, and its colours on the character's geoms."""
import mujoco
import numpy as np
import torch

from core.character.humanoid import humanoid
from core.diffusion.denoiser import Denoiser, DenoiserConfig
from core.diffusion.prior import Prior
from core.diffusion.schedule import NoiseSchedule
from core.diffusion.sds import sds_losses, sds_residuals
from core.motion.features import FeatureNormalizer, feature_layout
from core.prior.reward import SMPReward
from viewers.heat import heat_rgba


def _prior():
    torch.manual_seed(0)
    net = Denoiser(DenoiserConfig(width=32, layers=1, heads=2, mlp_ratio=2, time_channels=32)).eval()
    return Prior(net, FeatureNormalizer(np.zeros(114), np.ones(114)), feature_layout(humanoid()), NoiseSchedule(50))


def test_residuals_average_to_the_losses():
    p = _prior()
    x = torch.randn(5, 10, 114)
    res = sds_residuals(p, x, generator=torch.Generator().manual_seed(1))
    L = sds_losses(p, x, generator=torch.Generator().manual_seed(1))
    assert res.shape == (5, 3, 10, 114)
    torch.testing.assert_close(res.mean(dim=(2, 3)), L, rtol=1e-5, atol=1e-6)


def test_one_residual_pass_gives_the_reward_and_the_heat_of_two():
    """Playback scores each step once: the residuals of one pass give the same reward as the
    reward's own pass and the same heat as body_heat's own pass, on the same noise draw."""
    spec = humanoid()
    p = _prior()
    calls = [0]
    eps = p.eps_fn()

    def counted(x_t, t):
        calls[0] += 1
        return eps(x_t, t)

    x = np.random.default_rng(0).normal(size=(4, 10, 114))
    one, two = SMPReward(p, eps_fn=counted, seed=3), SMPReward(p, eps_fn=counted, seed=3)
    res = one.residuals(x)
    assert calls[0] == 1 and res.shape == (4, 3, 10, 114)
    r1 = one(x, update=False, losses=res.mean(axis=(2, 3)))
    h1 = one.body_heat(x, spec, residuals=res)
    assert calls[0] == 1  # neither needed another pass
    r2 = two(x, update=False)
    np.testing.assert_allclose(r1.losses, r2.losses, rtol=1e-5)
    np.testing.assert_allclose(r1.rewards, r2.rewards, rtol=1e-5)
    two.generator.manual_seed(3)  # body_heat's own pass on the same draw
    np.testing.assert_allclose(h1, two.body_heat(x, spec), rtol=1e-5)


def test_body_heat_points_at_the_disturbed_body():
    """With the exact denoiser of a point-mass prior at 0 (eps_hat = x_t / sqrt(1 - abar)),
    the residual is sqrt(abar / (1 - abar)) * x0 channel by channel, so only a disturbed
    body's channels light up."""
    spec = humanoid()
    p = _prior()
    abar = p.schedule.alphas_cumprod.float()

    def point_mass_eps(x_t, t):
        return x_t / (1 - abar[t]).sqrt().view(-1, 1, 1)

    rew = SMPReward(p, eps_fn=point_mass_eps, seed=0)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(32, 10, 114)) * 0.3
    rew(x)  # running means from "typical" windows
    base = rew.body_heat(x, spec).mean(axis=0)
    np.testing.assert_allclose(base, 1.0, atol=0.35)  # everything as expected: about 1
    foot = spec.body_index("right_foot")
    bad = x.copy()
    bad[..., p.layout.body_channels(spec)[foot]] *= 4.0
    heat = rew.body_heat(bad, spec).mean(axis=0)
    assert heat.shape == (spec.num_bodies,) and int(np.argmax(heat)) == foot
    assert heat[foot] > 8 * base[foot]
    others = np.delete(heat, foot)
    np.testing.assert_allclose(others, np.delete(base, foot), rtol=0.25)


def test_heat_rgba_colours_only_character_geoms():
    spec = humanoid()
    model = mujoco.MjModel.from_xml_path(str(spec.mjcf_path))
    heat = np.ones(spec.num_bodies)
    heat[spec.body_index("head")] = 10.0
    rgba = heat_rgba(model.geom_bodyid, heat)
    floor = model.geom("floor").id
    head = model.geom("head").id
    pelvis = model.geom("pelvis").id
    assert np.isnan(rgba[floor]).all()
    assert rgba[head, 0] > 0.8 and rgba[head, 2] < 0.2  # red
    assert rgba[pelvis, 2] > 0.8 and rgba[pelvis, 0] < 0.3  # blue
