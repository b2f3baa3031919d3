"""The diffusion prior: schedule, denoiser, checkpoint format, training/resume, samplers, SDS."""
from __future__ import annotations

import os
import pickle
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from core.diffusion import checkpoint as ckpt_mod
from core.diffusion.checkpoint import load_prior, read_checkpoint, save_prior
from core.diffusion.denoiser import Denoiser, DenoiserConfig
from core.diffusion.sampling import ddim_sample, ddpm_sample, sample_windows
from core.diffusion.schedule import NoiseSchedule
from core.diffusion.sds import sds_losses
from core.diffusion.train import TrainConfig, load_train_config, prepare_windows, train_prior
from core.errors import ConfigError, DataError, MismatchError
from core.eval.separation import roc_auc
from core.files import SaveError

torch.set_num_threads(2)
ROOT = Path(__file__).resolve().parent.parent
DATASETS = ROOT / "resources" / "datasets"


def tiny_cfg(out: Path, dataset: Path = DATASETS / "clip_walk.toml", **kw) -> TrainConfig:
    base = dict(dataset=str(dataset), out=str(out), steps=3, batch=32, width=32, layers=1, heads=2,
                eval_every=3, checkpoint_every=3, log_every=1, ema_start=2, ema_every=1, progress_bar=False)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, shared_data):
    out = tmp_path_factory.mktemp("tiny")
    return train_prior(tiny_cfg(out, DATASETS / "walk_jog_run.toml"))


def test_schedule_values():
    s = NoiseSchedule(50)
    ab = s.alphas_cumprod
    assert ab.shape == (50,)
    assert torch.allclose(ab[[8, 15, 22]], torch.tensor([0.917, 0.761, 0.556], dtype=ab.dtype), atol=1e-3)
    assert bool((ab[1:] < ab[:-1]).all())
    x0, eps, t = torch.randn(4, 10, 114), torch.randn(4, 10, 114), torch.tensor([0, 8, 22, 49])
    xt = s.q_sample(x0, t, eps)
    assert torch.allclose(s.x0_from_eps(xt, t, eps), x0, atol=1e-3)
    assert torch.allclose(s.eps_from_x0(xt, t, x0), eps, atol=1e-4)
    with pytest.raises(ConfigError):
        NoiseSchedule(50, "linear")


def test_denoiser_shapes_and_size():
    torch.manual_seed(0)
    assert abs(Denoiser(DenoiserConfig()).num_parameters() - 2.72e6) < 0.02e6  # FACTS §4
    net = Denoiser(DenoiserConfig(width=32, layers=1, heads=2, num_styles=3))
    x, t = torch.randn(5, 10, 114), torch.randint(0, 50, (5,))
    assert net(x, t, torch.tensor([0, 1, 2, 3, 3])).shape == (5, 10, 114)
    assert torch.equal(net(x, t, None), net(x, t, torch.full((5,), 3)))  # None = the null label
    with pytest.raises(ValueError):
        net(torch.randn(2, 9, 114), t[:2])
    with pytest.raises(ConfigError):
        DenoiserConfig(width=30, heads=4)


def test_checkpoint_round_trip(tiny, tmp_path):
    p = load_prior(tiny.checkpoint, expect_layout=tiny.prior.layout)
    assert p.styles == ["jog", "run", "walk"] and p.meta["step"] == 3
    assert not p.denoiser.training
    x, t = torch.randn(6, 10, 114), torch.randint(0, 50, (6,))
    s = torch.tensor([0, 1, 2, 3, 0, 1])
    assert torch.equal(p.denoiser(x, t, s), tiny.prior.denoiser(x, t, s))
    np.testing.assert_array_equal(p.normalizer.std, tiny.prior.normalizer.std)
    header, tensors = read_checkpoint(tiny.checkpoint)
    assert header["character_id"] == "smp_humanoid_v1" and header["schedule"] == {"num_steps": 50, "kind": "squaredcos_cap_v2"}
    assert any(k.startswith("optim.") for k in tensors) and "rng.torch" in tensors
    other = replace(p.layout, window=12)
    with pytest.raises(MismatchError, match="window"):
        load_prior(tiny.checkpoint, expect_layout=other)
    with pytest.raises(MismatchError, match="character_id"):
        load_prior(tiny.checkpoint, expect_character="robot_v2")


def test_foreign_files_rejected(tmp_path):
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(os.urandom(1000))
    with pytest.raises(DataError, match="junk.safetensors"):
        load_prior(junk)
    from safetensors.torch import save_file
    other = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(3)}, str(other), metadata={"format": "pt"})
    with pytest.raises(DataError, match="other.safetensors.*format"):
        load_prior(other)
    with pytest.raises(DataError, match="not found"):
        load_prior(tmp_path / "missing.safetensors")


class _Evil:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_pickle_disguised_as_checkpoint_is_not_executed(tmp_path):
    marker = tmp_path / "pwned"
    assert pickle.loads(pickle.dumps(_Evil(str(marker)))) is not None and marker.exists()  # the payload works
    marker.unlink()
    for name, writer in (("a.safetensors", lambda f: f.write_bytes(pickle.dumps(_Evil(str(marker))))),
                         ("b.safetensors", lambda f: torch.save({"x": _Evil(str(marker))}, f))):
        f = tmp_path / name
        writer(f)
        with pytest.raises(DataError, match=name):
            load_prior(f)
        assert not marker.exists()


def test_crash_mid_save_keeps_previous_checkpoint(tiny, tmp_path, monkeypatch):
    import shutil
    dst = tmp_path / "prior.safetensors"
    shutil.copy(tiny.checkpoint, dst)
    real_open = ckpt_mod.atomic_open

    @contextmanager
    def crashing_open(path, mode="wb"):
        with real_open(path, mode) as f:
            class Half:
                n = 0

                def write(self, b):
                    Half.n += 1
                    if Half.n > 1:
                        raise SaveError("simulated crash after a partial write")
                    return f.write(b)
            yield Half()

    monkeypatch.setattr(ckpt_mod, "atomic_open", crashing_open)
    monkeypatch.setattr(ckpt_mod, "_CHUNK", 1024)
    p = tiny.prior
    net = Denoiser(p.denoiser.cfg)
    with pytest.raises(SaveError):
        save_prior(dst, model=net, ema=net, normalizer=p.normalizer, layout=p.layout, schedule=p.schedule,
                   styles=p.styles, data_summary={}, step=999)
    assert load_prior(dst).meta["step"] == 3
    assert sorted(x.name for x in tmp_path.iterdir()) == ["prior.safetensors"]  # no temp left


class _Killed(Exception):
    pass


def test_resume_continues_step_count(tmp_path, shared_data):
    def kill_at_7(rec):
        if rec["step"] == 7:
            raise _Killed

    cfg = tiny_cfg(tmp_path / "a", steps=10, checkpoint_every=5)
    with pytest.raises(_Killed):
        train_prior(cfg, progress=kill_at_7)
    assert read_checkpoint(tmp_path / "a")[0]["step"] == 5
    resumed = train_prior(cfg)
    assert resumed.step == 10 and [h["step"] for h in resumed.history] == [6, 7, 8, 9, 10]
    fresh = train_prior(tiny_cfg(tmp_path / "b", steps=10, checkpoint_every=5))
    for a, b in zip(resumed.prior.denoiser.parameters(), fresh.prior.denoiser.parameters()):
        assert torch.allclose(a, b, atol=1e-6)
    with pytest.raises(ConfigError, match="another output folder"):
        train_prior(tiny_cfg(tmp_path / "a", steps=12, width=64))


def test_world_frame_prior(tmp_path, shared_data):
    """frame = "world": the prior trains on world-axis windows, says so in its checkpoint, and a
    resume under the other frame is refused rather than mixing the two."""
    from core.diffusion.checkpoint import load_prior
    from core.motion.features import feature_layout
    from core.motion.library import load_library

    res = train_prior(tiny_cfg(tmp_path / "w", frame="world", holdout=0.0))
    prior = load_prior(tmp_path / "w")
    lib = load_library(DATASETS / "clip_walk.toml")
    assert res.step == 3 and prior.layout == feature_layout(lib.spec, frame="world")
    x = lib.windows(frame="world")[0]  # the normalizer was fitted on these, not on heading-frame windows
    np.testing.assert_allclose(prior.normalizer.mean, x.reshape(-1, x.shape[-1]).mean(0), atol=1e-6)
    h = lib.windows()[0]  # the walk keeps to heading ~0, so the frames differ little, but far beyond 1e-6
    assert np.abs(h.reshape(-1, h.shape[-1]).mean(0) - prior.normalizer.mean).max() > 1e-3
    # The inspector perturbs windows in the prior's own frame.
    from core.eval.inspect_prior import perturbed_sets
    from core.motion.features import motion_windows
    clip = lib.clips[0].motion
    sets = perturbed_sets(clip, prior)
    np.testing.assert_allclose(sets["real"], motion_windows(clip, lib.spec, frame="world"))
    from core.diffusion import perturb
    np.testing.assert_allclose(sets["time warp x2"], perturb.time_warped(clip, lib.spec, 2.0, frame="world"))
    assert np.abs(sets["time warp x2"] - perturb.time_warped(clip, lib.spec, 2.0)).max() > 1e-3
    with pytest.raises(ConfigError, match="'world'-frame features.*frame = 'heading'"):
        train_prior(tiny_cfg(tmp_path / "w", steps=6))
    with pytest.raises(ConfigError, match='frame must be "heading" or "world"'):
        tiny_cfg(tmp_path / "x", frame="global")
    bad = tmp_path / "bad.toml"
    bad.write_text('dataset = "x.toml"\nframe = "local"\n')
    with pytest.raises(ConfigError, match=f'{bad}: frame must be "heading" or "world".*got .local.'):
        load_train_config(bad)


def test_normalizer_floor_is_a_prior_setting(tiny, tmp_path, shared_data):
    """normalizer_std_min floors each channel's std (the reference's 0.2 by default); a resume under
    another floor is refused, as the saved normalizer would silently win."""
    from core.motion.library import load_library

    assert tiny.prior.normalizer.std.min() >= 0.2 - 1e-6
    torch.manual_seed(3)
    res = train_prior(tiny_cfg(tmp_path / "f", normalizer_std_min=0.02, holdout=0.0))
    after = torch.rand(1)
    torch.manual_seed(3)
    assert torch.equal(after, torch.rand(1))  # the seed picked the first weights; the caller's generator is as it was
    x = load_library(DATASETS / "clip_walk.toml").windows()[0]
    raw = x.reshape(-1, x.shape[-1]).std(0)
    np.testing.assert_allclose(res.prior.normalizer.std, np.maximum(raw, 0.02), rtol=1e-4)
    assert (res.prior.normalizer.std < 0.2).sum() > 10
    with pytest.raises(ConfigError, match="normalizer_std_min = 0.02.*asks for 0.2"):
        train_prior(tiny_cfg(tmp_path / "f", steps=6, holdout=0.0))
    for bad in (0.0, float("nan"), "0.1", True):
        with pytest.raises(ConfigError, match="normalizer_std_min must be a number"):
            tiny_cfg(tmp_path / "g", normalizer_std_min=bad)


def test_bad_inputs(tiny, tmp_path):
    short = tmp_path / "short.toml"
    short.write_text('[[clips]]\nfile = "data:motions/deepmimic/motions/humanoid3d_walk.txt"\nend = 4\n')
    with pytest.raises(DataError, match="fewer than one window"):
        train_prior(tiny_cfg(tmp_path / "s", short))
    with pytest.raises(ConfigError, match="known styles: jog, run, walk"):
        tiny.prior.eps_fn("zombie")
    with pytest.raises(ConfigError, match="loss"):
        tiny_cfg(tmp_path, loss="huber")
    from core.motion.library import ClipEntry, load_library
    lib = load_library(DATASETS / "clip_walk.toml")
    m = lib.clips[0].motion
    jr = m.joint_rot.copy()
    jr[10] = np.nan
    lib.clips[0] = ClipEntry(replace(m, joint_rot=jr), 1.0, source="broken_walk.txt")
    with pytest.raises(DataError, match="NaN"):
        prepare_windows(tiny_cfg(tmp_path / "n"), lib)


def test_samplers_and_cfg(tiny):
    p = tiny.prior
    g = torch.Generator().manual_seed(0)
    x = ddpm_sample(p.eps_fn(), p.schedule, (3, 10, 114), g)
    y = ddim_sample(p.eps_fn("run", 2.0), p.schedule, (3, 10, 114), 10, g)
    assert x.shape == y.shape == (3, 10, 114) and torch.isfinite(x).all() and torch.isfinite(y).all()
    xt, t = torch.randn(4, 10, 114), torch.full((4,), 15)
    e_c, e_0 = p.eps_fn("run")(xt, t), p.eps_fn(None)(xt, t)
    assert torch.allclose(p.eps_fn("run", 2.5)(xt, t), e_0 + 2.5 * (e_c - e_0), atol=1e-5)
    raw = sample_windows(p, 5, "ddim", steps=5, generator=g, batch=4)
    assert raw.shape == (5, 10, 114)
    assert torch.allclose(p.normalize(p.denormalize(x)), x, atol=1e-5)


def test_sds_losses_shape_and_determinism(tiny):
    p = tiny.prior
    x = torch.randn(7, 10, 114)
    a = sds_losses(p, x, generator=torch.Generator().manual_seed(3), chunk=3)
    b = sds_losses(p, x, generator=torch.Generator().manual_seed(3), chunk=3)
    assert a.shape == (7, 3) and torch.equal(a, b) and bool((a > 0).all())
    with pytest.raises(ValueError):
        sds_losses(p, x, timesteps=(50,))


# --- the learning test ----------------------------------------------------------------------
def test_roc_auc():
    assert roc_auc(np.array([0.0, 1.0]), np.array([2.0, 3.0])) == 1.0
    assert roc_auc(np.array([2.0, 3.0]), np.array([0.0, 1.0])) == 0.0
    assert roc_auc(np.array([1.0]), np.array([1.0])) == 0.5
    # Against the pairwise definition, with ties (rounded scores).
    rng = np.random.default_rng(3)
    neg, pos = rng.normal(size=40).round(1), (rng.normal(size=30) + 0.7).round(1)
    pairs = (pos[:, None] > neg[None]).mean() + 0.5 * (pos[:, None] == neg[None]).mean()
    assert roc_auc(neg, pos) == pytest.approx(pairs, abs=1e-12)
    with pytest.raises(ValueError, match="both sides"):
        roc_auc(np.array([]), pos)


def test_block_losses_partition_the_ensemble_loss():
    """The feature blocks tile a frame's channels, so their losses weighted by their channel share
    add up to the ensemble loss, which is the SDS loss of the same noise draw."""
    from core.character.humanoid import humanoid
    from core.diffusion.prior import Prior
    from core.diffusion.sds import sds_residuals
    from core.eval.separation import BLOCKS, block_losses, channel_share
    from core.motion.features import FeatureNormalizer, feature_layout

    layout = feature_layout(humanoid())
    torch.manual_seed(0)
    net = Denoiser(DenoiserConfig(width=32, layers=1, heads=2, channels=layout.per_frame)).eval()
    prior = Prior(net, FeatureNormalizer(np.zeros(layout.per_frame), np.ones(layout.per_frame)), layout,
                  NoiseSchedule(50))
    x = np.random.default_rng(0).normal(size=(20, layout.window, layout.per_frame)).astype(np.float32)
    got = block_losses(prior, x, seed=5)
    share = channel_share(prior)
    assert sum(share.values()) == pytest.approx(1.0)
    np.testing.assert_allclose(sum(share[b] * got[b] for b in BLOCKS), got["all"], rtol=1e-5)
    ref = sds_residuals(prior, torch.as_tensor(x), generator=torch.Generator().manual_seed(5))
    np.testing.assert_allclose(got["all"], ref.mean(dim=(1, 2, 3)).numpy(), rtol=1e-5)
    chunked = block_losses(prior, x, seed=5, chunk=7)  # chunks that do not divide the batch: other draws
    assert chunked["all"].shape == (20,) and np.isfinite(chunked["all"]).all()


LEARN_DATASET = """name = "walk_run_long12"
[[clips]]
file = "data:motions/deepmimic/motions/humanoid3d_walk.txt"
mirror = true
[[clips]]
file = "data:motions/deepmimic/motions/humanoid3d_run.txt"
mirror = true
[[clips]]
file = "data:motions/deepmimic/long/humanoid3d_long_walk1.txt"
mirror = true
[[clips]]
file = "data:motions/deepmimic/long/humanoid3d_long_walk2.txt"
mirror = true
"""


@pytest.mark.slow
@pytest.mark.timeout(1200)  # ~30 s on a quiet 2-core machine; minutes when other jobs share it
def test_frozen_frames_hold_the_pose_and_still_zeroes_root_velocity(shared_data):
    from core.diffusion import perturb as P
    from core.motion.features import feature_layout
    from core.motion.library import load_library
    from core.motion.loaders import load_any

    spec = load_library(DATASETS / "clip_walk.toml").spec
    m = load_any(shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt", spec, None)
    real, hitch, still = P.real_windows(m, spec), P.frozen(m, spec, 5), P.frozen(m, spec, 5, still=True)
    layout = feature_layout(spec)
    vel = np.zeros(layout.per_frame, dtype=bool)
    for name in ("root_vel", "root_ang"):
        vel[layout.slice(name)] = True
    assert hitch.shape == still.shape == real.shape
    rot = layout.slice("joint_rot")  # local joint rotations (positions are relative to the last frame)
    np.testing.assert_allclose(hitch[:, :5, rot], real[:, :5, rot], atol=1e-6)  # the first half is real
    # The last five frames are one pose: the same joint rotations in each.
    assert np.abs(hitch[:, 5:, rot] - hitch[:, 5:6, rot]).max() < 1e-6
    assert np.abs(hitch[:, 5:, vel]).max() > 0.1  # a hitch keeps the walking velocity
    np.testing.assert_array_equal(still[:, 5:, vel], 0.0)  # a dead stop has none
    np.testing.assert_array_equal(still[..., ~vel], hitch[..., ~vel])


def test_held_pose_is_one_frame_of_the_clip_standing_still(shared_data):
    from core.diffusion import perturb as P
    from core.motion.features import feature_layout
    from core.motion.library import load_library
    from core.motion.loaders import load_any

    spec = load_library(DATASETS / "clip_walk.toml").spec
    m = load_any(shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt", spec, None)
    real, held = P.real_windows(m, spec, stride=4), P.held_pose(m, spec, stride=4)
    layout = feature_layout(spec)
    assert held.shape == real.shape
    still = np.zeros(layout.per_frame, dtype=bool)
    for name in ("root_vel", "root_ang"):
        still[layout.slice(name)] = True
    np.testing.assert_array_equal(held[..., still], 0.0)
    # Every frame is the real window's last one (its velocities aside): the pose, height and key
    # bodies where the walker was at that instant, and the root not moving over the window.
    np.testing.assert_allclose(held[..., ~still], np.repeat(real[:, -1:, ~still], real.shape[1], axis=1), atol=1e-9)
    assert np.abs(real[:, :-1, layout.slice("joint_rot")] - real[:, -1:, layout.slice("joint_rot")]).max() > 0.1
    world = P.held_pose(m, spec, stride=4, frame="world")
    np.testing.assert_allclose(world[:, :, layout.slice("root_pos")][..., :2], 0.0, atol=1e-12)


@pytest.mark.timeout(900)  # ~2 min on a quiet 2-core machine; past the default 300 s beside a training run
def test_small_prior_separates_real_from_perturbed(tmp_path, shared_data):
    """Trained on walk, run and two long walks; judged on long_walk3, a clip it never saw."""
    from core.diffusion import perturb as P
    from core.motion.library import load_library

    ds = tmp_path / "ds.toml"
    ds.write_text(LEARN_DATASET)
    cfg = TrainConfig(dataset=str(ds), out=str(tmp_path / "prior"), steps=800, batch=128, lr=2e-3, loss="mse",
                      width=64, layers=2, heads=4, ema_start=560, ema_every=1, ema_decay=0.99, holdout=0,
                      eval_every=800, checkpoint_every=800, log_every=800, progress_bar=False, seed=0)
    prior = train_prior(cfg).prior
    spec = load_library(DATASETS / "clip_walk.toml").spec
    held = shared_data / "motions/deepmimic/long/humanoid3d_long_walk3.txt"
    from core.motion.loaders import load_any
    m = load_any(held, spec, None).resampled(30.0)
    donor_ds = tmp_path / "donor.toml"
    donor_ds.write_text('[[clips]]\nfile = "data:motions/deepmimic/motions/humanoid3d_jog.txt"\n'
                        '[[clips]]\nfile = "data:motions/deepmimic/motions/humanoid3d_crawl.txt"\n')
    donor = load_library(donor_ds).windows()[0]
    rng = np.random.default_rng(0)
    real = P.real_windows(m, spec, stride=3)
    fakes = {
        "noise": P.noisy(real, prior.normalizer.std, 0.3, rng),
        "wrong_mirror": P.wrong_mirror(m, spec, stride=3),
        "other_root": P.swapped_root(real, donor, prior.layout, rng),
        "fast3x": P.time_warped(m, spec, 3.0, stride=2),
        "frozen5": P.frozen(m, spec, 5, stride=3),
    }
    g = torch.Generator().manual_seed(0)

    def score(x: np.ndarray, repeats: int = 4) -> np.ndarray:
        xn = torch.as_tensor(prior.normalize(x), dtype=torch.float32).repeat(repeats, 1, 1)
        return sds_losses(prior, xn, (22, 15, 8), generator=g).mean(1).view(repeats, -1).mean(0).numpy()

    s_real = score(real)
    aucs = {k: roc_auc(s_real, score(v)) for k, v in fakes.items()}
    print("AUC", {k: round(v, 3) for k, v in aucs.items()})
    for k in ("noise", "wrong_mirror", "other_root"):
        assert aucs[k] >= 0.95, (k, aucs)
    # Timing errors need a longer-trained prior; this one must at least not prefer them to real motion.
    assert aucs["fast3x"] > 0.6, aucs
    # The per-block breakdown: the freeze stops the root, and the root's own channels see it better
    # than the whole loss, in which the frozen joints (easy to denoise) outweigh them.
    from core.eval.separation import block_aucs
    blocks = block_aucs(prior, real, {"other_root": fakes["other_root"], "frozen5": fakes["frozen5"]})
    print("block AUC", {k: {b: round(a, 2) for b, a in v.items()} for k, v in blocks.items()})
    assert blocks["other_root"]["all"] >= 0.95, blocks  # the same loss as above, another noise draw
    assert blocks["frozen5"]["root_pos"] > blocks["frozen5"]["all"] + 0.1, blocks

    # The SMP reward on features read back from MuJoCo set to the clip's poses ranks real
    # motion above its perturbations just as well (the reward issue's check).
    from dataclasses import replace as _replace

    from core.prior.reward import SMPReward

    from core.sim.replay import replay_windows

    def sim_windows(motion):
        return replay_windows(spec, motion, stride=3)

    sim_real = sim_windows(m)
    mirrored = _replace(m, joint_rot=m.joint_rot[:, spec.mirror_index[1:] - 1])
    sim_fakes = {"noise": P.noisy(sim_real, prior.normalizer.std, 0.3, rng),
                 "wrong_mirror": sim_windows(mirrored),
                 "other_root": P.swapped_root(sim_real, donor, prior.layout, rng)}
    reward = SMPReward(prior, seed=0)
    reward(sim_real)  # one call to settle the per-timestep normalizer, as training would
    r_real = reward(sim_real, update=False).rewards
    for k, v in sim_fakes.items():
        auc = roc_auc(-r_real, -reward(v, update=False).rewards)  # higher reward = more real
        assert auc >= 0.95, (k, auc)


def test_shipped_prior_and_dataset_configs_parse():
    from core.diffusion.train import load_train_config
    from core.motion.library import load_dataset_file

    priors = sorted((ROOT / "resources" / "priors").glob("*.toml"))
    assert len(priors) >= 9
    for p in priors:
        c = load_train_config(p)
        assert Path(c.dataset).is_file(), (p, c.dataset)
        load_dataset_file(c.dataset)
    assert len(load_dataset_file(DATASETS / "styles_bandai.toml")["clips"]) == 45


def test_folded_inference_matches_the_network():
    """The folded inference path (conditioning folded into the weights) is the same function as the
    network: per timestep and style run, under CFG, under bf16 autocast, and after a weight changes."""
    from core.diffusion.folded import MAX_RUNS, FoldedDenoiser, folded

    torch.manual_seed(0)
    for styles in (0, 3):
        net = Denoiser(DenoiserConfig(width=32, layers=2, heads=4, num_styles=styles)).eval()
        for p in net.parameters():  # trained-like scales: the modulation and gates are not ~0
            p.data.add_(0.05 * torch.randn_like(p))
        f = folded(net)
        assert isinstance(f, FoldedDenoiser) and folded(net) is f
        x = torch.randn(3 * 40, 10, 114)
        t = torch.tensor([22, 15, 8]).repeat_interleave(40)
        s = None if not styles else torch.cat([torch.full((60,), 1), torch.full((60,), styles)])  # CFG halves
        with torch.no_grad():
            ref = net(x, t, s)
            np.testing.assert_allclose(f(x, t, s).numpy(), ref.numpy(), rtol=1e-4, atol=1e-5)
            one = f(x[:5], torch.tensor(8), None if not styles else torch.full((5,), 2))  # a scalar t
            np.testing.assert_allclose(one.numpy(), net(x[:5], torch.tensor(8), None if not styles else
                                                        torch.full((5,), 2)).numpy(), rtol=1e-4, atol=1e-5)
            with torch.autocast("cpu", dtype=torch.bfloat16):
                plain16, fold16 = net(x, t, s).float(), f(x, t, s).float()
            scale = ref.abs().max()
            assert (fold16 - ref).abs().max() < 3 * max((plain16 - ref).abs().max(), 1e-3 * scale)
            many = torch.arange(MAX_RUNS + 1).repeat_interleave(2)  # too many runs: the plain network
            assert torch.equal(f(x[:len(many)], many), net(x[:len(many)], many))
            net.blocks[0].attn.out.weight.add_(0.3)  # an in-place change makes a new fold
            np.testing.assert_allclose(f(x, t, s).numpy(), net(x, t, s).numpy(), rtol=1e-4, atol=1e-5)
        y = f(x[:4], t[:4], None if s is None else s[:4])  # with gradients on: the network itself
        assert y.requires_grad
    assert folded(torch.nn.Linear(2, 2)).__class__ is torch.nn.Linear  # not a Denoiser: as it is


def test_folded_inference_is_safe_from_two_threads():
    """The trainer's reward thread and the main thread (GSI) may call one prior at once: each gets its own answer."""
    import threading

    from core.diffusion.folded import CACHE, folded

    torch.manual_seed(1)
    net = Denoiser(DenoiserConfig(width=32, layers=1, heads=2)).eval()
    f = folded(net)
    x = torch.randn(6, 10, 114)
    with torch.no_grad():
        want = {t: net(x, torch.tensor(t)) for t in range(2 * CACHE)}  # more timesteps than the cache holds
    bad = []

    def work(ts):
        with torch.no_grad():
            for _ in range(3):
                for t in ts:
                    if not torch.allclose(f(x, torch.tensor(t)), want[t], rtol=1e-4, atol=1e-5):
                        bad.append(t)

    threads = [threading.Thread(target=work, args=(list(range(k, 2 * CACHE, 2)),)) for k in (0, 1)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not bad
