"""scripts/save_run.py: a run saved in git comes back on another machine and resumes where it was saved."""
from __future__ import annotations

import shutil
import tarfile

import pytest

from core.jobs.run_dir import RunDir
from core.rl.cli import train_main
from script_helpers import load_script


def _config(path, out, iterations: int) -> None:
    path.write_text(f'out = "{out}"\ntask = "target_speed"\nreward = "none"\nnum_envs = 4\nrollout_steps = 8\n'
                    f'iterations = {iterations}\ncheckpoint_every = 2\nkeep_checkpoints = 3\nthreads = 1\n'
                    '[ppo]\nactor_hidden = [16]\ncritic_hidden = [16]\n')


def test_saved_run_restores_on_a_new_machine_and_resumes(tmp_path, capsys):
    save_run = load_script("save_run")
    here, there, saved = tmp_path / "here", tmp_path / "there", tmp_path / "saved"
    cfg = tmp_path / "exp.toml"
    _config(cfg, here / "speed", 6)
    assert train_main(cfg) == 0
    run = RunDir(here / "speed")
    assert len(run.list_checkpoints()) == 3  # 2, 4, 6 (and best): only the newest is saved

    archive = save_run.save(run.path, saved)
    with tarfile.open(archive) as tar:
        names = sorted(tar.getnames())
    assert "speed/checkpoints/iter_000006.safetensors" in names and "speed/metrics.jsonl" in names
    assert "speed/checkpoints/best.safetensors" in names
    assert not any("iter_000004" in n or "iter_000002" in n for n in names)
    from core.files import folder_lock
    with folder_lock(run.path, "a test"), pytest.raises(SystemExit, match="a trainer is running there"):
        save_run.save(run.path, saved)  # never while it trains

    # the new machine: a start of the run that never got to a checkpoint, kept aside, then the save
    (there / "speed").mkdir(parents=True)
    (there / "speed" / "log.txt").write_text("a start that was killed early")
    assert save_run.restore("speed", there, saved) == 0
    aside = [p for p in there.iterdir() if p.name.startswith("speed.before-restore-")]
    assert len(aside) == 1 and (aside[0] / "log.txt").read_text() == "a start that was killed early"
    assert not [p for p in there.iterdir() if p.name.startswith(".restore-")]  # no staging left behind
    back = RunDir(there / "speed")
    assert back.best_path.is_file()
    assert back.latest_checkpoint().name == "iter_000006.safetensors"
    assert [r["iteration"] for r in back.metrics()] == [1, 2, 3, 4, 5, 6]
    _config(cfg, there / "speed", 8)
    assert train_main(cfg) == 0
    assert [r["iteration"] for r in back.metrics()] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert any(e["event"] == "resumed" and e["iteration"] == 6 for e in back.events())

    # a folder that trains on its own is not overwritten by an older save
    capsys.readouterr()
    assert save_run.restore("speed", there, saved) == 0
    assert "has checkpoints of its own" in capsys.readouterr().out
    assert back.latest_checkpoint().name == "iter_000008.safetensors"
    # nothing saved under that name: nothing to do
    assert save_run.restore("another", there, saved) == 0 and not (there / "another").exists()


def test_an_archive_with_paths_outside_its_run_is_refused(tmp_path):
    save_run = load_script("save_run")
    saved = tmp_path / "saved"
    saved.mkdir()
    evil = tmp_path / "evil.txt"
    evil.write_text("x")
    with tarfile.open(saved / "speed.tar.gz", "w:gz") as tar:
        tar.add(evil, arcname="speed/../../escaped.txt")
    with pytest.raises(SystemExit, match="outside speed/"):
        save_run.restore("speed", tmp_path / "runs", saved)
    assert not (tmp_path / "escaped.txt").exists()
    shutil.rmtree(saved)
