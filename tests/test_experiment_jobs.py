"""Experiment configs as queue jobs: the queued job trains what `main.py train --config` trains."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from core.errors import ConfigError
from core.jobs.experiments import (FIELD_OF, FILE_RELATIVE, QUEUE_DECIDES, describe_settings, list_experiments,
                                   spec_from_experiment)
from core.jobs.queue import OWN_TRAINER_KEYS, JobQueue
from core.jobs.worker import trainer_config
from core.rl.config import TrainerConfig, load_trainer_config

ROOT = Path(__file__).resolve().parent.parent
TINY = """
name = "tiny_speed"
description = "a two-iteration target-speed run without a prior"
task = "target_speed"
task_config = { speed_range = [1.0, 2.0] }
reward = "none"
num_envs = 4
rollout_steps = 8
iterations = 2
seed = 5

[ppo]
actor_hidden = [32, 16]
critic_hidden = [24]
action_std = 0.02
actor_lr = 3e-5
"""


def test_the_mapping_covers_every_key_a_job_owns():
    assert set(FIELD_OF) | set(QUEUE_DECIDES) == set(OWN_TRAINER_KEYS)
    assert not set(FIELD_OF) & set(QUEUE_DECIDES)


@pytest.mark.parametrize("path", list_experiments(), ids=lambda p: p.stem)
def test_every_shipped_experiment_queues_as_itself(path, tmp_path):
    spec = spec_from_experiment(path)
    spec.check_submittable()
    job_cfg = TrainerConfig.from_dict(trainer_config(spec, tmp_path / "run")).to_dict()
    own = load_trainer_config(path).to_dict()
    for k in FILE_RELATIVE:  # the job keeps them relative to the project, where its worker runs
        if job_cfg[k]:
            assert not Path(job_cfg[k]).is_absolute() and (ROOT / job_cfg[k]).resolve() == Path(own[k]), k
            job_cfg[k] = own[k]
    differ = {k for k in own if own[k] != job_cfg[k]} - {"out", "name"}  # the queue names the run and its folder
    assert not differ, {k: (own[k], job_cfg[k]) for k in differ}
    assert job_cfg["name"] == spec.label() and spec.label().startswith(own["name"] or path.stem)
    assert job_cfg["out"] == str(tmp_path / "run")


def test_fields_given_override_the_experiment_and_a_sweep_keeps_its_settings(tmp_path):
    p = tmp_path / "tiny_speed.toml"
    p.write_text(TINY)
    spec = spec_from_experiment(p, seed=9, iterations=7)
    assert (spec.title, spec.task, spec.seed, spec.iterations, spec.num_envs) == ("tiny_speed", "target_speed", 9, 7, 4)
    assert spec.extra["ppo"]["actor_lr"] == 3e-5 and spec.label() == "tiny_speed-s9"
    q = JobQueue(tmp_path / "queue.json")
    jobs = q.add_sweep(spec, [], [0, 1])
    assert [j.spec.seed for j in jobs] == [0, 1] and all(j.spec.extra == spec.extra for j in jobs)
    p.write_text(TINY.replace("3e-5", "1e-3"))  # the job holds a copy: editing the file changes nothing queued
    assert JobQueue(tmp_path / "queue.json").jobs[0].spec.extra["ppo"]["actor_lr"] == 3e-5
    text = describe_settings(spec.extra)
    assert text.startswith("a two-iteration") and "ppo.actor_lr = 3e-05" in text and "reward = none" in text


@pytest.mark.parametrize("bad, named", [("ppo.actor_rate = 1e-4", "ppo.actor_rate"),
                                        ("num_env = 4", "num_env"),
                                        ("iterations = 'many'", "iterations")])
def test_a_broken_experiment_is_refused_with_the_file_and_key_named(tmp_path, bad, named):
    p = tmp_path / "broken.toml"
    key, value = bad.split(" = ")
    if key.startswith("ppo."):
        p.write_text(TINY.replace("[ppo]\n", f"[ppo]\n{key[4:]} = {value}\n"))
    else:
        p.write_text(f"{key} = {value}\n" + TINY.replace(f"\n{key} = ", "\n# "))
    with pytest.raises(ConfigError) as err:
        spec_from_experiment(p)
    assert str(p) in str(err.value) and named.split(".")[-1] in str(err.value)


def main(*args):
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)


def test_a_job_queued_from_an_experiment_trains_its_settings_in_a_worker(tmp_path):
    exp = tmp_path / "tiny_speed.toml"
    exp.write_text(TINY)
    runs = str(tmp_path / "runs")
    r = main("queue", "--runs", runs, "add", "--experiment", str(exp), "--seed", "3")
    assert r.returncode == 0 and "tiny_speed-s3" in r.stdout, r.stderr
    r = main("queue", "--runs", runs, "run", "--poll-seconds", "0.5")
    assert r.returncode == 0 and "1 finished" in r.stdout, r.stderr + r.stdout
    run_dir = Path(json.loads((tmp_path / "runs/queue.json").read_text())["jobs"][0]["run_dir"])
    cfg = json.loads((run_dir / "spec.json").read_text())["config"]
    assert (cfg["seed"], cfg["num_envs"], cfg["rollout_steps"], cfg["task_config"]) == (3, 4, 8, {"speed_range": [1.0, 2.0]})
    assert (cfg["ppo"]["actor_hidden"], cfg["ppo"]["critic_hidden"], cfg["ppo"]["actor_lr"]) == ([32, 16], [24], 3e-5)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [row["iteration"] for row in rows] == [1, 2] and rows[-1]["samples"] == 2 * 4 * 8


def test_queue_add_without_task_or_experiment_says_what_to_give(tmp_path):
    r = main("queue", "--runs", str(tmp_path / "runs"), "add", "--iterations", "3")
    assert r.returncode == 2 and "--task" in r.stderr and "--experiment" in r.stderr and "Traceback" not in r.stderr
    r = main("queue", "--runs", str(tmp_path / "runs"), "add", "--experiment", str(tmp_path / "nope.toml"))
    assert r.returncode == 2 and "nope.toml" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "runs/queue.json").exists() or not json.loads(
        (tmp_path / "runs/queue.json").read_text())["jobs"]


def test_the_job_dialog_starts_from_an_experiment(qtbot, tmp_path, monkeypatch):
    from app.panels import job_dialog

    good, broken = tmp_path / "tiny_speed.toml", tmp_path / "broken.toml"
    good.write_text(TINY)
    broken.write_text("num_env = 4\n")
    monkeypatch.setattr(job_dialog, "list_experiments", lambda: [broken, good])
    dlg = job_dialog.JobDialog()
    qtbot.addWidget(dlg)
    assert dlg.base_spec().extra == {} and dlg.experiment.count() == 3
    dlg.experiment.setCurrentIndex(2)
    spec = dlg.base_spec()
    assert (spec.title, spec.task, spec.num_envs, spec.iterations, spec.seed, spec.w_task) == (
        "tiny_speed", "target_speed", 4, 2, 5, 1.0)
    assert spec.extra["ppo"]["actor_hidden"] == [32, 16] and "ppo.actor_lr = 3e-05" in dlg.experiment_note.toPlainText()
    dlg.seed.setValue(11)  # the fields still edit the job
    assert dlg.base_spec().seed == 11 and dlg.base_spec().extra == spec.extra
    dlg.task.setCurrentText("getup")  # which has no speed_range: the dialog stays open and says why
    dlg.accept()
    assert dlg.result() != dlg.DialogCode.Accepted and "speed_range" in dlg.experiment_note.toPlainText()
    dlg.task.setCurrentText("target_speed")
    dlg.accept()
    assert dlg.result() == dlg.DialogCode.Accepted
    dlg.experiment.setCurrentIndex(1)  # a broken file: named, nothing carried, the choice undone
    assert "broken.toml" in dlg.experiment_note.toPlainText() and "num_env" in dlg.experiment_note.toPlainText()
    assert dlg.experiment.currentIndex() == 0 and dlg.base_spec().extra == {} and dlg.base_spec().title == ""


def test_a_field_given_works_out_the_defaults_again_as_train_config_does():
    """Weights the file leaves to the defaults follow the task the job ends up with."""
    path = ROOT / "resources/experiments/imitation_run.toml"
    imitation = spec_from_experiment(path)
    assert (imitation.w_prior, imitation.w_task) == (1.0, 0.0)
    speed = spec_from_experiment(path, task="target_speed", seed=4)
    want = load_trainer_config(path, {"task": "target_speed"})
    assert (speed.task, speed.seed, speed.w_prior, speed.w_task) == ("target_speed", 4, 0.5, 0.5)
    assert (want.prior_weight, want.task_weight) == (0.5, 0.5)
    with pytest.raises(ConfigError, match="num_envs"):  # the fields given are checked with the file
        spec_from_experiment(path, num_envs=0)


def test_a_prior_weighted_zero_keeps_the_reward_a_gsi_experiment_needs(tmp_path):
    path = ROOT / "resources/experiments/dodgeball_cpu.toml"
    spec = spec_from_experiment(path, w_prior=0.0)
    cfg = TrainerConfig.from_dict(trainer_config(spec, tmp_path / "run"))
    want = load_trainer_config(path, {"prior_weight": 0.0})
    assert (cfg.reward, cfg.prior_weight, cfg.state_init) == (want.reward, 0.0, "gsi") == ("smp", 0.0, "gsi")


def test_queue_sweeps_an_experiments_seeds_and_refuses_what_its_worker_would(tmp_path):
    exp = tmp_path / "tiny_speed.toml"
    exp.write_text(TINY)
    runs = str(tmp_path / "runs")
    r = main("queue", "--runs", runs, "sweep", "--experiment", str(exp), "--seeds", "1", "2")
    assert r.returncode == 0, r.stderr
    jobs = json.loads((tmp_path / "runs/queue.json").read_text())["jobs"]
    assert [j["spec"]["seed"] for j in jobs] == [1, 2] and {j["spec"]["title"] for j in jobs} == {"tiny_speed"}
    # getup has no speed_range: refused now, by name, rather than by the worker later
    r = main("queue", "--runs", runs, "add", "--experiment", str(exp), "--task", "getup")
    assert r.returncode == 2 and "speed_range" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(json.loads((tmp_path / "runs/queue.json").read_text())["jobs"]) == 2


def test_a_free_text_name_makes_a_plain_run_folder(tmp_path):
    from core.jobs.local_runner import prepare_run_dir
    from core.jobs.queue import Job, JobSpec

    job = Job(id="abc123", spec=JobSpec(title="speed/lr 3e-5: ../x"))
    rd = prepare_run_dir(tmp_path, job)
    assert rd.path.parent == tmp_path and "/" not in rd.path.name and " " not in rd.path.name
    assert rd.path.name.endswith("-speed_lr_3e-5_.._x-s0-abc123")


def test_a_dialog_built_from_a_job_shows_and_keeps_it(qtbot):
    from app.panels.job_dialog import JobDialog
    from core.jobs.queue import JobSpec

    base = JobSpec(task="steering", prior="p.safetensors", style="old", w_prior=0.25, w_task=0.75, num_envs=16,
                   iterations=7, seed=4, torch_threads=2, title="mine", extra={"ppo": {"actor_lr": 3e-5}})
    dlg = JobDialog(base=base)
    qtbot.addWidget(dlg)
    assert dlg.base_spec() == base and "ppo.actor_lr = 3e-05" in dlg.experiment_note.toPlainText()


def test_a_job_is_refused_when_queued_for_what_its_prior_cannot_give(tmp_path):
    """The prior, the recipe and the styles a job names are checked when it is queued (the dialog and
    `queue add/sweep` call check_job), each refusal naming what is wrong, not when the worker starts."""
    from core.errors import SMPError
    from core.jobs.queue import JobSpec
    from core.jobs.worker import check_job
    from core.prior.recipe import Recipe, masked, style
    from tests.studio_helpers import tiny_prior

    prior = str(tiny_prior(tmp_path))  # styles "happy" and "sad"
    check_job(JobSpec(task="steering", prior=prior, style="happy"))
    check_job(JobSpec(task="steering", prior=prior), styles=["happy", "sad"])

    def refused(spec, *words, styles=None):
        with pytest.raises(SMPError) as info:
            check_job(spec, styles)
        assert all(w in str(info.value) for w in words), str(info.value)

    refused(JobSpec(task="steering", prior=prior, style="zombie"), prior, "unknown style 'zombie'", "happy, sad")
    refused(JobSpec(task="steering", prior=prior), "'zombie'", styles=["happy", "zombie"])
    refused(JobSpec(task="steering", prior=str(tmp_path / "nope.safetensors")), "nope.safetensors")
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00" * 64)
    refused(JobSpec(task="steering", prior=str(garbage)), "garbage.safetensors")
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    refused(JobSpec(task="steering", recipe=str(bad_json)), "bad.json")
    lacking = tmp_path / "lacking.json"
    Recipe(prior=prior, root=style("zombie")).save(lacking)
    refused(JobSpec(task="steering", recipe=str(lacking)), str(lacking), "unknown style 'zombie'")
    overlap = tmp_path / "overlap.json"
    Recipe(prior=prior, root=masked([(["upper"], style("happy")), (["upper"], style("sad"))])).save(overlap)
    refused(JobSpec(task="steering", recipe=str(overlap)), "overlaps")
    good = tmp_path / "good.json"
    Recipe(prior=prior, root=style("sad", 2.0)).save(good)
    check_job(JobSpec(task="steering", recipe=str(good)))
    # a recipe names its styles: a style (or a style sweep) beside it would be ignored, so it is refused
    refused(JobSpec(task="steering", recipe=str(good), style="happy"), "style", "recipe")
    refused(JobSpec(task="steering", recipe=str(good)), "recipe", styles=["happy", "sad"])


def test_the_job_dialog_refuses_a_style_sweep_over_a_recipe_and_a_style_its_prior_lacks(qtbot, tmp_path):
    from app.panels.job_dialog import JobDialog
    from core.prior.recipe import Recipe, style
    from tests.studio_helpers import tiny_prior

    prior = str(tiny_prior(tmp_path))
    recipe = tmp_path / "sad.json"
    Recipe(prior=prior, root=style("sad")).save(recipe)
    dlg = JobDialog()
    qtbot.addWidget(dlg)
    dlg.task.setCurrentText("steering")
    dlg.recipe.setText(str(recipe))
    dlg.sweep.setChecked(True)
    dlg.styles.setText("happy, sad")
    dlg.seeds.setText("0-1")
    dlg.accept()  # every job would train the recipe's "sad", whatever its name said
    assert dlg.result() != dlg.DialogCode.Accepted and "recipe" in dlg.experiment_note.toPlainText()
    dlg.recipe.setText("")
    dlg.prior.setText(prior)
    dlg.styles.setText("happy, zombie")
    dlg.accept()
    assert dlg.result() != dlg.DialogCode.Accepted and "zombie" in dlg.experiment_note.toPlainText()
    dlg.seeds.setText("3-1")
    dlg.styles.setText("happy, sad")
    dlg.accept()
    assert dlg.result() != dlg.DialogCode.Accepted and "counts down" in dlg.experiment_note.toPlainText()
    dlg.seeds.setText("1-3")
    dlg.accept()
    assert dlg.result() == dlg.DialogCode.Accepted


def test_the_job_dialog_stores_a_typed_relative_path_as_its_worker_will_find_it(qtbot, tmp_path, monkeypatch):
    from app.panels.job_dialog import JobDialog
    from tests.studio_helpers import tiny_prior

    prior = tiny_prior(tmp_path / "mine")  # outside the project, where the worker runs
    monkeypatch.chdir(tmp_path)
    dlg = JobDialog()
    qtbot.addWidget(dlg)
    dlg.task.setCurrentText("steering")
    dlg.prior.setText(str(prior.relative_to(tmp_path)))  # typed relative to the studio's folder
    dlg.styles.setText("happy")
    dlg.accept()
    assert dlg.result() == dlg.DialogCode.Accepted, dlg.experiment_note.toPlainText()
    assert dlg.job_spec().prior == str(prior.resolve())
    demo = "resources/demo/target_speed/prior.safetensors"  # inside the project: kept relative to it
    if (ROOT / demo).exists():
        dlg.prior.setText(str(ROOT / demo))
        assert dlg.job_spec().prior == demo
