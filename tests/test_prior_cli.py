"""The prior commands as a user runs them: train (and resume), sample, inspect."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--set", "width=32", "--set", "layers=1", "--set", "heads=2", "--set", "batch=64",
        "--set", "eval_every=20", "--set", "checkpoint_every=20", "--set", "log_every=10",
        "--set", "progress_bar=false", "--set", "ema_start=0"]


def run(*args):
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT, env=dict(os.environ))


@pytest.fixture(scope="module")
def tiny_prior(shared_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("prior")
    r = run("prior", "train", "--dataset", str(ROOT / "resources/datasets/clip_walk.toml"), "--out", str(out),
            "--steps", "20", *TINY)
    assert r.returncode == 0, r.stderr
    return out


def test_train_resumes_to_more_steps(tiny_prior):
    from core.diffusion.checkpoint import load_prior

    assert load_prior(tiny_prior).meta["step"] == 20
    r = run("prior", "train", "--dataset", str(ROOT / "resources/datasets/clip_walk.toml"), "--out", str(tiny_prior),
            "--steps", "40", *TINY)
    assert r.returncode == 0, r.stderr
    assert load_prior(tiny_prior).meta["step"] == 40


def test_sample_writes_viewable_motions(tiny_prior, tmp_path):
    r = run("prior", "sample", str(tiny_prior), "--out", str(tmp_path), "--n", "3", "--sampler", "ddim", "--steps", "5")
    assert r.returncode == 0, r.stderr
    files = sorted(tmp_path.glob("*.npz"))
    assert len(files) == 3
    r = run("motion", "info", str(files[0]))
    assert r.returncode == 0 and "10 at 30" in r.stdout


def test_inspect_writes_curves(tiny_prior, tmp_path, shared_data):
    clip = shared_data / "motions/deepmimic/motions/humanoid3d_run.txt"
    r = run("prior", "inspect", str(tiny_prior), "--motion", str(clip), "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "inspect_run.json").read_text())
    assert len(res["curves"]["real"]) == 50 and "time warp x2" in res["curves"]
    assert (tmp_path / "inspect_run.png").stat().st_size > 10_000


def test_unknown_style_and_bad_config_are_clear(tiny_prior, tmp_path):
    r = run("prior", "sample", str(tiny_prior), "--out", str(tmp_path), "--style", "happy")
    assert r.returncode == 2 and "style" in r.stderr and "Traceback" not in r.stderr
    r = run("prior", "train", "--dataset", str(ROOT / "resources/datasets/clip_walk.toml"), "--out", str(tmp_path),
            "--set", "wdith=3")
    assert r.returncode == 2 and "wdith" in r.stderr


def test_export_is_smaller_scores_the_same_and_cannot_be_resumed(tiny_prior, tmp_path):
    import torch

    from core.diffusion.checkpoint import checkpoint_file, load_prior
    from core.diffusion.sds import sds_losses

    out = tmp_path / "demo" / "prior.safetensors"
    r = run("prior", "export", str(tiny_prior), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size < 0.4 * checkpoint_file(tiny_prior).stat().st_size
    a, b = load_prior(tiny_prior), load_prior(out)
    x = torch.randn(8, a.layout.window, a.layout.per_frame, generator=torch.Generator().manual_seed(0))
    noise = torch.randn((3,) + x.shape, generator=torch.Generator().manual_seed(1))
    la = sds_losses(a, x, [22, 15, 8], noise=noise)
    lb = sds_losses(b, x, [22, 15, 8], noise=noise)
    assert torch.equal(torch.as_tensor(la), torch.as_tensor(lb))
    r = run("prior", "train", "--dataset", str(ROOT / "resources/datasets/clip_walk.toml"), "--out", str(out.parent),
            "--steps", "40", *TINY)
    assert r.returncode != 0 and "exported" in r.stderr and "Traceback" not in r.stderr
    r = run("prior", "export", str(out), "--out", str(out))
    assert r.returncode != 0 and "overwrite" in r.stderr
