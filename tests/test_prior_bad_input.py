"""Bad input to the prior commands gets one clear line naming the file or option and what is expected:
train settings (--set, --steps), damaged checkpoints on resume and on load, out-of-range schedules,
and sample options. Everything runs on files made here: a generated clip, a tiny trained prior and
damaged copies of it (no shared data needed)."""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from app.cli import main
from core.diffusion.checkpoint import load_prior, read_checkpoint
from core.diffusion.denoiser import DenoiserConfig
from core.diffusion.sampling import sample_windows
from core.diffusion.schedule import NoiseSchedule
from core.diffusion.train import TrainConfig, train_prior
from core.errors import ConfigError, DataError
from tests.studio_helpers import rest_motion, tiny_prior

TINY = dict(steps=2, batch=8, width=16, layers=1, heads=2, mlp_ratio=2, holdout=0.0, eval_every=1,
            checkpoint_every=1, log_every=1, ema_start=0, ema_every=1, progress_bar=False, threads=0)


def cli(capsys, *argv: str) -> tuple[int, str]:
    """``main.py`` in this process: its exit code and its stderr (an SMPError is one 'error:' line;
    anything else propagates and fails the test with its traceback)."""
    capsys.readouterr()
    rc = main(list(argv))
    return rc, capsys.readouterr().err


def rewrite(file: Path, header=None, tensors=None) -> None:
    """Damage a checkpoint in place: ``header(h)`` and ``tensors(t)`` edit the parsed header and tensors."""
    raw = file.read_bytes()
    t = st_load(raw)
    n = int.from_bytes(raw[:8], "little")
    meta = json.loads(raw[8:8 + n])["__metadata__"]
    h = json.loads(meta["header"])
    if header is not None:
        header(h)
    if tensors is not None:
        tensors(t)
    meta["header"] = json.dumps(h)
    file.write_bytes(st_save({k: v.contiguous() for k, v in t.items()}, metadata=meta))


@pytest.fixture(scope="module", autouse=True)
def _optimizer_imported():
    """torch imports its compiler stack (seconds) the first time an optimizer is built; pay it once here
    rather than in whichever test trains first."""
    torch.optim.AdamW([torch.zeros(1, requires_grad=True)])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A one-clip dataset of a generated clip (the rest pose sliding forward)."""
    from core.motion.storage import save_motion

    d = tmp_path_factory.mktemp("data")
    save_motion(rest_motion(frames=60, step=0.01, name="slide"), d / "slide.npz")
    (d / "ds.toml").write_text('[[clips]]\nfile = "slide.npz"\n')
    return d / "ds.toml"


@pytest.fixture(scope="module")
def config(dataset) -> Path:
    """A tiny prior config TOML next to the dataset."""
    f = dataset.parent / "tiny.toml"
    f.write_text(f'dataset = "{dataset.name}"\n' + "".join(
        f"{k} = {json.dumps(v) if not isinstance(v, bool) else str(v).lower()}\n" for k, v in TINY.items()))
    return f


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory) -> Path:
    """A resumable checkpoint (weights, EMA, AdamW state, RNG) after 2 steps."""
    out = tmp_path_factory.mktemp("trained")
    res = train_prior(TrainConfig(dataset=str(dataset), out=str(out), **TINY))
    return res.checkpoint


@pytest.fixture(scope="module")
def random_prior(tmp_path_factory) -> Path:
    return tiny_prior(tmp_path_factory.mktemp("random"))


# --- D2: every train setting is type- and range-checked ----------------------------------------

BAD_SETTINGS = [
    ("steps", "abc"), ("steps", "NaN"), ("steps", "1.5"), ("steps", "0"),
    ("seed", "abc"), ("seed", "1.5"), ("seed", "-1"),
    ("lr", "abc"), ("lr", "NaN"), ("lr", "-1"), ("lr", "0"), ("lr", "Infinity"), ("lr", "1e9"),
    ("weight_decay", "NaN"), ("weight_decay", "-1"),
    ("holdout", "abc"), ("cfg_dropout", "NaN"), ("cfg_dropout", "nan"),
    ("ema_decay", "abc"), ("ema_every", "1.5"), ("ema_start", "abc"),
    ("grad_clip", "NaN"), ("grad_clip", "-1"),
    ("heads", "0"), ("heads", "3"), ("width", "abc"),
    ("diffusion_steps", "abc"), ("diffusion_steps", "1"), ("diffusion_steps", "1000000000"),
    ("threads", "-1"), ("threads", "abc"),
    ("batch", "1.5"), ("batch", '"8"'), ("batch", "10000000"),
    ("dataset", "5"), ("progress_bar", "abc"), ("progress_bar", "1"),
]


@pytest.mark.parametrize("key,value", BAD_SETTINGS)
def test_bad_train_setting_is_one_line_naming_the_key(capsys, config, tmp_path, key, value):
    out = tmp_path / "out"
    rc, err = cli(capsys, "prior", "train", "--config", str(config), "--out", str(out), "--set", f"{key}={value}")
    assert rc == 2 and err.startswith("error:") and err.count("\n") == 1, err
    assert f"{key} must" in err or (key == "heads" and "heads must divide width" in err), err
    assert not out.exists()  # refused before anything is written


def test_train_setting_bounds_are_stated(tmp_path):
    with pytest.raises(ConfigError, match=r"lr must be a finite number in \(0, 1\], got 2"):
        TrainConfig(lr=2.0)
    with pytest.raises(ConfigError, match="heads must divide width: width 16 is not a multiple of heads 3"):
        TrainConfig(width=16, heads=3)
    with pytest.raises(ConfigError, match=r"grad_clip must be a finite number >= 0 \(0: no clipping\)"):
        TrainConfig(grad_clip=float("nan"))
    TrainConfig(lr=1.0, weight_decay=0.0, grad_clip=0.0, seed=0, threads=0, ema_start=0)  # the edges are allowed
    for bad in (dict(heads=0), dict(width=True), dict(window=1.5), dict(num_styles=-1)):
        with pytest.raises(ConfigError, match="denoiser"):
            DenoiserConfig(**bad)


def test_set_without_equals_is_refused(capsys, config, tmp_path):
    rc, err = cli(capsys, "prior", "train", "--config", str(config), "--out", str(tmp_path / "o"), "--set", "width")
    assert rc == 2 and "--set expects KEY=VALUE" in err, err


# --- D3: --steps 0 is refused, not ignored --------------------------------------------------------

@pytest.mark.parametrize("steps", ["0", "-3"])
def test_steps_zero_or_negative_is_refused(capsys, config, tmp_path, steps):
    out = tmp_path / "out"
    rc, err = cli(capsys, "prior", "train", "--config", str(config), "--out", str(out), "--steps", steps)
    assert rc == 2 and "--steps must be a positive integer" in err, err
    assert not out.exists()


def test_steps_option_wins_over_set(capsys, config, dataset, tmp_path):
    rc, err = cli(capsys, "prior", "train", "--config", str(config), "--out", str(tmp_path / "a"),
                  "--set", "steps=1", "--steps", "3")
    assert rc == 0, err
    assert load_prior(tmp_path / "a").meta["step"] == 3
    rc, err = cli(capsys, "prior", "train", "--dataset", str(dataset), "--out", str(tmp_path / "b"),
                  *[a for k, v in TINY.items() if k != "progress_bar" for a in ("--set", f"{k}={v}")],
                  "--set", "progress_bar=false", "--set", "dataset=elsewhere.toml", "--steps", "1")
    assert rc == 0, err  # --dataset wins over --set dataset=..., no duplicate-argument TypeError
    assert load_prior(tmp_path / "b").meta["step"] == 1


# --- H2: the schedule's step count is bounded --------------------------------------------------------

def test_schedule_step_count_is_bounded(random_prior, tmp_path, capsys):
    assert NoiseSchedule(10_000).alphas_cumprod.shape == (10_000,)
    for bad in (10_001, 1.5, "50", True):
        with pytest.raises(ConfigError, match="must be an integer in 2..10000"):
            NoiseSchedule(bad)
    f = tmp_path / "big.safetensors"
    shutil.copy(random_prior, f)
    rewrite(f, header=lambda h: h["schedule"].update(num_steps=20_000))
    with pytest.raises(DataError, match=f"{f}: bad layout or schedule.*2..10000, got 20000"):
        load_prior(f)
    rc, err = cli(capsys, "prior", "sample", str(f), "--out", str(tmp_path / "s"), "--n", "1")
    assert rc == 2 and str(f) in err and "2..10000" in err, err
    assert not (tmp_path / "s").exists()


# --- D4: resuming from a damaged checkpoint ------------------------------------------------------------

def _param_key(t, which="exp_avg"):
    return next(k for k in sorted(t) if k.startswith("optim.") and k.endswith("." + which) and t[k].dim() > 0)


DAMAGE = {
    "step_str": (dict(header=lambda h: h.update(step="abc")), "'step' must be an integer"),
    "step_neg": (dict(header=lambda h: h.update(step=-100)), "'step' must be an integer"),
    "step_huge": (dict(header=lambda h: h.update(step=10 ** 30)), "'step' must be an integer"),
    "groups_str": (dict(header=lambda h: h.update(optimizer_param_groups="abc")), "'optimizer_param_groups'"),
    "groups_short": (dict(header=lambda h: h["optimizer_param_groups"][0].update(
        params=h["optimizer_param_groups"][0]["params"][:3])), "must list the model's parameters"),
    "groups_betas": (dict(header=lambda h: h["optimizer_param_groups"][0].update(betas=[0.9, 1.0])), "'betas'"),
    "groups_lr_str": (dict(header=lambda h: h["optimizer_param_groups"][0].update(lr="abc")), "'lr' must be"),
    "optim_key": (dict(tensors=lambda t: t.update({"optim.x.exp_avg": t.pop(_param_key(t))})),
                  "must be named optim.<parameter"),
    "optim_missing": (dict(tensors=lambda t: t.pop(_param_key(t, "exp_avg_sq"))), "expected ['exp_avg'"),
    "optim_shape": (dict(tensors=lambda t: t.update({_param_key(t): t[_param_key(t)][:1].clone()})),
                    "must be a float tensor of shape"),
    "optim_nan": (dict(tensors=lambda t: t[_param_key(t)].fill_(math.nan)), "holds NaN"),
    "rng_short": (dict(tensors=lambda t: t.update({"rng.torch": torch.zeros(3, dtype=torch.uint8)})),
                  "'rng.torch' must be a uint8 vector of 5056 bytes"),
    "std_short": (dict(tensors=lambda t: t.update({"normalizer.std": t["normalizer.std"][:5].clone()})),
                  "'normalizer.std' must be a float vector of 114 values"),
    "std_zero": (dict(tensors=lambda t: t["normalizer.std"].zero_()), "'normalizer.std' must be > 0"),
    "model_nan": (dict(tensors=lambda t: t["model.proj_in.weight"].fill_(math.nan)),
                  "training weights 'proj_in.weight' hold NaN"),
    "schedule_big": (dict(header=lambda h: h["schedule"].update(num_steps=20_000)), "bad schedule"),
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_resume_refuses_a_damaged_checkpoint_and_keeps_it(trained, dataset, tmp_path, case):
    damage, expect = DAMAGE[case]
    out = tmp_path / "out"
    out.mkdir()
    f = out / trained.name
    shutil.copy(trained, f)
    rewrite(f, **damage)
    before = f.read_bytes()
    with pytest.raises(DataError) as exc:
        train_prior(TrainConfig(dataset=str(dataset), out=str(out), **{**TINY, "steps": 4}))
    assert str(f) in str(exc.value) and expect in str(exc.value), str(exc.value)
    assert f.read_bytes() == before  # the damaged checkpoint is left as it was, nothing overwritten


def test_resume_from_an_intact_checkpoint_still_continues(trained, dataset, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(trained, out / trained.name)
    res = train_prior(TrainConfig(dataset=str(dataset), out=str(out), **{**TINY, "steps": 3}))
    assert res.step == 3 and torch.isfinite(res.prior.denoiser.proj_in.weight).all()


# --- D5: load_prior validates the normalizer and the weights ------------------------------------------

LOAD_DAMAGE = {
    "mean_short": (lambda t: t.update({"normalizer.mean": t["normalizer.mean"][:10].clone()}),
                   "'normalizer.mean' must be a float vector of 114 values"),
    "std_nan": (lambda t: t["normalizer.std"].fill_(math.nan), "'normalizer.std' holds NaN"),
    "mean_inf": (lambda t: t["normalizer.mean"].__setitem__(3, math.inf), "'normalizer.mean' holds NaN or infinity"),
    "std_negative": (lambda t: t["normalizer.std"].__setitem__(0, -1.0), "'normalizer.std' must be > 0"),
    "ema_nan": (lambda t: t["ema.blocks.0.attn.out.weight"].__setitem__((0, 0), math.nan),
                "EMA weights 'blocks.0.attn.out.weight' hold NaN"),
    "ema_int": (lambda t: t.update({"ema.proj_out.weight": t["ema.proj_out.weight"].to(torch.int32)}),
                "must be floating point"),
}


@pytest.mark.parametrize("case", sorted(LOAD_DAMAGE))
def test_load_and_export_refuse_a_bad_normalizer_or_weights(random_prior, tmp_path, capsys, case):
    damage, expect = LOAD_DAMAGE[case]
    f = tmp_path / "bad.safetensors"
    shutil.copy(random_prior, f)
    rewrite(f, tensors=damage)
    with pytest.raises(DataError) as exc:
        load_prior(f)
    assert str(exc.value).startswith(f"{f}: ") and expect in str(exc.value), str(exc.value)
    dst = tmp_path / "export" / "prior.safetensors"
    rc, err = cli(capsys, "prior", "export", str(f), "--out", str(dst))
    assert rc == 2 and expect in err, err
    assert not dst.exists()  # not copied


def test_an_intact_prior_still_loads_and_reads_its_header(random_prior):
    p = load_prior(random_prior)
    assert p.normalizer.mean.shape == (114,) and p.schedule.num_steps == 50
    assert read_checkpoint(random_prior)[0]["schedule"] == {"num_steps": 50, "kind": "squaredcos_cap_v2"}


# --- D6: prior sample's --n and --cfg ----------------------------------------------------------------------

@pytest.mark.parametrize("option,value", [("--n", "0"), ("--n", "-3"), ("--n", "100000"), ("--cfg", "nan"),
                                          ("--cfg", "inf"), ("--cfg", "-5"), ("--cfg", "10.5"), ("--seed", "-1")])
def test_sample_options_are_checked(random_prior, tmp_path, capsys, option, value):
    out = tmp_path / "s"
    rc, err = cli(capsys, "prior", "sample", str(random_prior), "--out", str(out), option, value)
    assert rc == 2 and err.startswith(f"error: {option} must be"), err
    assert not out.exists()


def test_sample_windows_checks_its_arguments(random_prior):
    p = load_prior(random_prior)
    for n in (0, -3, 1.5):
        with pytest.raises(ConfigError, match="n .*must be a positive integer"):
            sample_windows(p, n)
    with pytest.raises(ConfigError, match="cfg_weight .*finite"):
        sample_windows(p, 1, cfg_weight=float("nan"))
    x = sample_windows(p, 2, "ddim", steps=2, style="happy", cfg_weight=2.0, generator=torch.Generator().manual_seed(0))
    assert x.shape == (2, 10, 114) and torch.isfinite(x).all()


def test_export_never_replaces_a_training_checkpoint_or_another_file(trained, tmp_path, capsys):
    import shutil

    victim = tmp_path / "other_run"
    shutil.copytree(trained.parent, victim)  # another prior's training folder, resumable
    before = (victim / "prior.safetensors").read_bytes()
    code, err = cli(capsys, "prior", "export", str(trained), "--out", str(victim))
    assert code == 2 and "training checkpoint" in err and "kept" in err
    assert (victim / "prior.safetensors").read_bytes() == before
    policy_like = tmp_path / "notes.safetensors"
    policy_like.write_bytes(b"my notes")
    code, err = cli(capsys, "prior", "export", str(trained), "--out", str(policy_like))
    assert code == 2 and "another file" in err and policy_like.read_bytes() == b"my notes"
    copy = tmp_path / "frozen.safetensors"
    assert cli(capsys, "prior", "export", str(trained), "--out", str(copy))[0] == 0
    assert cli(capsys, "prior", "export", str(trained), "--out", str(copy))[0] == 0  # an export may replace an export


@pytest.mark.parametrize("damage, words", [
    (lambda h: h["layout"].update(fps=0), "layout fps"),
    (lambda h: h["layout"].update(window=0), "layout window"),
    (lambda h: h["layout"]["blocks"].__setitem__(0, ["root_pos", -3, 3]), "starts at -3"),
    (lambda h: h["layout"]["blocks"].__setitem__(0, ["root_pos", 0, 10 ** 11]), "within 100000"),  # not a MemoryError
    (lambda h: h["layout"].update(blocks=[b for b in h["layout"]["blocks"] if b[0] != "root_rot"]), "unnamed"),
])
def test_a_damaged_feature_layout_is_refused_by_name(random_prior, tmp_path, damage, words):
    import shutil

    from core.diffusion.checkpoint import load_prior
    from core.errors import DataError

    bad = tmp_path / "prior.safetensors"
    shutil.copy(random_prior, bad)
    rewrite(bad, header=damage)
    with pytest.raises(DataError, match=words):
        load_prior(bad)


def test_a_resumed_training_goes_on_at_the_configs_learning_rate(trained, dataset, tmp_path):
    from core.diffusion.checkpoint import read_checkpoint

    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(trained, out / trained.name)
    res = train_prior(TrainConfig(dataset=str(dataset), out=str(out), **{**TINY, "steps": 3, "lr": 1.25e-4,
                                                                         "weight_decay": 0.02}))
    header, _ = read_checkpoint(res.checkpoint)
    groups = header["optimizer_param_groups"]
    assert res.step == 3 and all((g["lr"], g["weight_decay"]) == (1.25e-4, 0.02) for g in groups), groups
