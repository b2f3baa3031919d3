"""Bad input to the headless commands: one line naming the file or option and what is expected, no
traceback, no hang, and nothing already saved overwritten. The commands run in-process through
``app.cli.main`` (what ``main.py`` calls), so each case costs no interpreter start."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from app.cli import main
from core.errors import SMPError


def refused(capsys, *argv) -> str:
    """Run a command that must fail cleanly; its one-line error."""
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and "Traceback" not in err, (code, err)
    return err


@pytest.fixture
def a_file(tmp_path) -> Path:
    f = tmp_path / "afile"
    f.write_text("not a folder")
    return f


def test_an_output_under_a_file_names_the_file(capsys, shared_data, tmp_path, a_file):
    walk = shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt"
    err = refused(capsys, "motion", "convert", walk, "--out", a_file / "x.npz")
    assert f"{a_file} is a file, not a folder" in err
    from core.files import SaveError, atomic_write_text, folder_lock

    with pytest.raises(SaveError, match="is a file, not a folder"):
        atomic_write_text(a_file / "deeper" / "x.json", "{}")
    with pytest.raises(SaveError, match="is a folder"):
        atomic_write_text(tmp_path, "{}")
    with pytest.raises(SaveError, match="is a file, not a folder"):
        with folder_lock(a_file / "run"):
            pass
    assert a_file.read_text() == "not a folder"


def test_a_style_classifier_is_never_written_over_another_file(capsys, tmp_path):
    from tests.studio_helpers import tiny_prior

    prior = tiny_prior(tmp_path)
    before = prior.read_bytes()
    # refused before any training: the dataset is not even read
    err = refused(capsys, "prior", "classifier", "--dataset", tmp_path / "no_such.toml", "--out", prior)
    assert str(prior) in err and "'smp-prior" in err and "kept" in err
    err = refused(capsys, "prior", "classifier", "--dataset", tmp_path / "no_such.toml", "--out", tmp_path)
    assert "is a folder" in err
    assert prior.read_bytes() == before


def test_trainer_settings_that_would_lose_work_or_never_finish(capsys, tmp_path):
    from core.rl.config import TrainerConfig

    base = dict(task="target_speed", reward="none", num_envs=2, rollout_steps=4, iterations=1)
    with pytest.raises(SMPError, match="out must name the run's folder"):
        TrainerConfig(out="", **base)  # would train into whatever folder the command ran in
    with pytest.raises(SMPError, match="substeps must be at most"):
        TrainerConfig(out=str(tmp_path / "r"), substeps=1_000_000, **base)
    unused = TrainerConfig(out=str(tmp_path / "r"), style="walk", **base)  # what older runs saved: still loads
    with pytest.raises(SMPError, match="style .* conditions the SMP prior"):  # but no new run trains it
        unused.check_new_run()
    config = tmp_path / "styled.toml"
    config.write_text('task = "target_speed"\nreward = "none"\nstyle = "walk"\n')
    assert "conditions the SMP prior" in refused(capsys, "train", "--config", config)
    config = tmp_path / "tiny.toml"
    config.write_text('task = "target_speed"\nreward = "none"\nnum_envs = 2\nrollout_steps = 4\niterations = 1\n'
                      f'out = "{tmp_path / "run"}"\n')
    err = refused(capsys, "train", "--config", config, "task.x=1")
    assert "task.x" in err and "not a table" in err
    assert not (tmp_path / "run").exists()


def test_diffusion_steps_beyond_the_priors_noise_levels(tmp_path):
    from core.rl.config import TrainerConfig
    from core.rl.rewards import check_prior_inputs
    from tests.studio_helpers import tiny_prior

    prior = str(tiny_prior(tmp_path))
    ok = TrainerConfig(out=str(tmp_path / "r"), task="target_speed", prior=prior, diffusion_steps=[22, 15, 8])
    check_prior_inputs(ok)
    bad = TrainerConfig(out=str(tmp_path / "r"), task="target_speed", prior=prior, diffusion_steps=[100])
    with pytest.raises(SMPError, match=r"0\.\.49"):
        check_prior_inputs(bad)


def test_eval_options_and_folders(capsys, tmp_path, a_file):
    assert "no such run folder" in refused(capsys, "eval", tmp_path / "nope")
    assert "not a run folder" in refused(capsys, "eval", a_file)
    (tmp_path / "run").mkdir()
    assert "--episodes must be" in refused(capsys, "eval", tmp_path / "run", "--episodes", "0")


def _deepmimic_with_frame_time(shared_data, tmp_path, dt: float) -> Path:
    doc = json.loads((shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt").read_text())
    for frame in doc["Frames"]:
        frame[0] = dt
    out = tmp_path / f"walk_dt{dt:g}.txt"
    out.write_text(json.dumps(doc))
    return out


def test_absurd_frame_rates_are_refused_before_they_fill_the_memory(capsys, shared_data, tmp_path):
    # a frame time of 1e6 s: resampling it to 30 Hz would build a billion frames
    err = refused(capsys, "motion", "info", _deepmimic_with_frame_time(shared_data, tmp_path, 1e6))
    assert "frame rate must be" in err and "1e+06 s" in err
    walk = shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt"
    for fps in ("nan", "inf", "1e12", "-30", "0"):
        err = refused(capsys, "motion", "convert", walk, "--fps", fps, "--out", tmp_path / "w.npz")
        assert "cannot resample" in err, fps
    assert not (tmp_path / "w.npz").exists()
    err = refused(capsys, "motion", "convert", walk, "--out", tmp_path / "w.bvh")
    assert "unknown output type" in err


def test_a_motion_file_for_another_skeleton_size(tmp_path):
    import numpy as np

    from core.motion.motion import Motion

    m = Motion(fps=30.0, root_pos=np.zeros((3, 3)), root_rot=np.tile([1.0, 0, 0, 0], (3, 1)),
               joint_rot=np.tile([1.0, 0, 0, 0], (3, 10, 1)))
    with pytest.raises(SMPError, match="10 joints per frame.*has 14"):
        m.validated("short.npz")


@pytest.mark.parametrize("option, value, words", [("--fps", "nan", "--fps must be"),
                                                 ("--seconds", "inf", "--seconds must be"),
                                                 ("--seconds", "-1", "--seconds must be")])
def test_motion_view_options(capsys, shared_data, tmp_path, option, value, words):
    walk = shared_data / "motions/deepmimic/motions/humanoid3d_walk.txt"
    assert words in refused(capsys, "motion", "view", walk, "--out", tmp_path / "v.png", option, value)


def test_studio_quit_after_out_of_range_is_refused_before_a_window_opens(capsys):
    import argparse

    from app.studio import run_studio

    for value in (math.nan, -1.0, 1e10):
        with pytest.raises(SMPError, match="--quit-after must be"):
            run_studio(argparse.Namespace(quit_after=value))


def test_the_queue_commands_use_the_studios_queue_from_any_folder(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the project: the default must not be ./runs/studio here
    monkeypatch.setenv("SMP_RUNS_DIR", str(tmp_path / "studio_runs"))
    assert main(["queue", "list"]) == 0
    assert f"{tmp_path / 'studio_runs' / 'queue.json'}: no jobs" in capsys.readouterr().out
    assert not (tmp_path / "runs").exists()


def test_a_run_folder_moved_elsewhere_resumes_where_it_is(tmp_path):
    import shutil

    from core.rl.config import TrainerConfig
    from core.rl.trainer import train

    base = dict(task="target_speed", reward="none", num_envs=2, rollout_steps=4, checkpoint_every=1, threads=1,
                ppo={"actor_hidden": [16], "critic_hidden": [16]})
    train(TrainerConfig(out=str(tmp_path / "here"), iterations=1, **base))
    shutil.move(tmp_path / "here", tmp_path / "there")
    res = train(TrainerConfig(out=str(tmp_path / "there"), iterations=2, **base))
    assert res.iteration == 2 and not (tmp_path / "here").exists()
    events = [json.loads(line) for line in (tmp_path / "there" / "events.jsonl").read_text().splitlines()]
    assert [e for e in events if e.get("event") == "resumed"], events  # went on from iteration 1, not afresh


def test_a_guidance_weight_past_the_recipes_range_is_refused(tmp_path):
    from core.rl.config import TrainerConfig

    with pytest.raises(SMPError, match=r"cfg_weight must be in \[0, 10\]"):
        TrainerConfig(out=str(tmp_path / "r"), task="target_speed", cfg_weight=1e30)


def test_a_policy_with_nan_in_its_normalizer_is_refused_by_file(tmp_path):
    import json as _json

    import torch
    from safetensors.torch import load as st_load, save as st_save

    from core.rl.checkpoint import load_policy
    from tests.studio_helpers import tiny_prior, tiny_run

    run = tiny_run(tmp_path, tiny_prior(tmp_path))
    ck = run / "checkpoints" / "iter_000002.safetensors"
    load_policy(ck)  # intact: loads
    raw = ck.read_bytes()
    n = int.from_bytes(raw[:8], "little")
    meta = _json.loads(raw[8:8 + n])["__metadata__"]
    t = st_load(raw)
    key = next(k for k in t if k.endswith("obs_norm.mean"))
    t[key] = torch.full_like(t[key], float("nan"))
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(st_save(t, metadata=meta))
    with pytest.raises(SMPError, match="non-finite values.*obs_norm.mean") as err:
        load_policy(bad)
    assert str(bad) in str(err.value)
