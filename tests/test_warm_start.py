"""A run started from another run's checkpoint (``init_from``): a branch at other settings."""
from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from core.errors import ConfigError, DataError, MismatchError
from core.jobs.run_dir import RunDir
from core.jobs.run_record import record_from_run
from core.rl.checkpoint import load_checkpoint
from core.rl.config import TrainerConfig, load_trainer_config
from core.rl.trainer import Trainer, train
from tests.studio_helpers import tiny_prior

PPO = dict(actor_hidden=[32, 32], critic_hidden=[32, 32])


def _cfg(out, prior, **kw) -> TrainerConfig:
    base = dict(out=str(out), task="target_speed", prior=str(prior), num_envs=8, rollout_steps=16, iterations=2,
                checkpoint_every=1, threads=1, ppo=dict(PPO))
    base.update(kw)
    return TrainerConfig(**base)


@pytest.fixture(scope="module")
def parent(tmp_path_factory):
    """A finished two-iteration SMP run: (its folder, its config, its prior)."""
    root = tmp_path_factory.mktemp("parent")
    prior = tiny_prior(root)
    cfg = _cfg(root / "parent", prior)
    train(cfg)
    return RunDir(cfg.out), cfg, prior


def test_a_branch_starts_from_its_parent_and_goes_on_at_its_own_settings(tmp_path, parent):
    run_a, cfg_a, prior = parent
    start = run_a.checkpoint_path(2)
    before = start.read_bytes()
    parent_rows = run_a.metrics()
    branch = _cfg(tmp_path / "branch", prior, iterations=4, init_from=str(start),
                  ppo=dict(PPO, actor_lr=1e-5, critic_lr=1e-4, action_std=0.03))

    # What the start takes over, before any iteration (in a folder of its own: a start logs there).
    tr = Trainer(dataclasses.replace(branch, out=str(tmp_path / "look")))
    try:
        tr.run.create()
        tr.warm_start(start)
        header, st, _, parent_tensors = load_checkpoint(start)
        got = tr.ppo.net.state_dict()
        for k, v in st["net"].items():
            if k != "log_std":
                assert torch.equal(got[k], v), k  # the weights and the observation normalizer
        assert torch.allclose(got["log_std"], torch.full_like(got["log_std"], math.log(0.03)))  # this run's std
        assert [g["lr"] for g in tr.ppo.actor_opt.param_groups] == [1e-5]
        assert [g["lr"] for g in tr.ppo.critic_opt.param_groups] == [1e-4]
        assert len(tr.ppo.actor_opt.state) > 0  # Adam's moments came over too
        assert tr.reward_model.state()[0]["inner"]["count"] == header["reward_state"]["inner"]["count"] == 2 * 128
        assert (tr.iteration, tr.samples) == (2, 2 * 128)
        # its random streams are its own (its seed's), not the parent's at the branch point
        fresh = Trainer(dataclasses.replace(branch, out=str(tmp_path / "fresh")))
        try:
            mine, new = tr.reward_model.state(), fresh.reward_model.state()
            assert mine[0]["rng"] == new[0]["rng"]
            assert torch.equal(mine[1]["smp.noise_rng"], new[1]["smp.noise_rng"])  # the SDS noise: as a fresh run's,
            assert not torch.equal(mine[1]["smp.noise_rng"], parent_tensors["smp.noise_rng"])  # not the parent's
        finally:
            fresh._close()
    finally:
        tr._close()

    res = train(branch)
    assert res.iteration == 4
    run_b = RunDir(branch.out)
    rows = run_b.metrics()
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert rows[:2] == parent_rows  # the inherited history, row for row
    assert [r["samples"] for r in rows[2:]] == [3 * 128, 4 * 128]
    ev = next(e for e in run_b.events() if e["event"] == "warm_started")
    assert ev["iteration"] == 2 and ev["inherited_rows"] == 2 and ev["changed"] == ["ppo"]
    assert any(k.startswith("the reward's state") for k in ev["kept"]) and "optimizer states" in ev["kept"]
    mu = load_checkpoint(run_b.latest_checkpoint())[0]["reward_state"]["inner"]
    assert mu["count"] == 4 * 128  # the reward's normalizer went on counting from the parent's
    # Its CPU hours count the inherited iterations; the parent is left as it was.
    assert record_from_run(run_b)["cpu_hours"] > record_from_run(run_a)["cpu_hours"] > 0
    assert start.read_bytes() == before and run_a.metrics() == parent_rows

    # A rerun resumes the branch from its own checkpoint (init_from is not read again).
    res = train(dataclasses.replace(branch, iterations=5))
    assert res.iteration == 5 and [r["iteration"] for r in run_b.metrics()] == [1, 2, 3, 4, 5]
    assert [e["event"] for e in run_b.events()].count("warm_started") == 1
    assert "resumed" in [e["event"] for e in run_b.events()]


def test_a_branch_under_another_reward_starts_its_normalizer_fresh(tmp_path, parent):
    run_a, _, prior = parent
    branch = _cfg(tmp_path / "branch", prior, reward="none", iterations=3, init_from=str(run_a.best_path))
    assert train(branch).iteration == 3
    ev = next(e for e in RunDir(branch.out).events() if e["event"] == "warm_started")
    assert not any(k.startswith("the reward's state") for k in ev["kept"]) and "reward" in ev["changed"]
    assert "the reward's state starts fresh" in (tmp_path / "branch" / "log.txt").read_text()


def test_a_branch_whose_parent_folder_has_no_metrics_counts_its_own(tmp_path, parent):
    run_a, _, prior = parent
    lone = tmp_path / "lone.safetensors"  # a checkpoint copied away from its run folder
    lone.write_bytes(run_a.checkpoint_path(2).read_bytes())
    branch = _cfg(tmp_path / "branch", prior, iterations=3, init_from=str(lone))
    assert train(branch).iteration == 3
    assert [r["iteration"] for r in RunDir(branch.out).metrics()] == [3]


def test_init_from_refusals_name_the_file_and_what_differs(tmp_path, parent):
    run_a, _, prior = parent
    start = run_a.checkpoint_path(2)
    cases = [
        (_cfg(tmp_path / "b1", prior, init_from=str(tmp_path / "nope.safetensors")), DataError, "nope.safetensors"),
        (_cfg(tmp_path / "b2", prior, init_from=str(prior)), DataError, "prior"),  # a prior, not a policy
        (_cfg(tmp_path / "b3", prior, init_from=str(start), iterations=3, ppo=dict(PPO, actor_hidden=[64])),
         MismatchError,
         "actor_hidden"),
        (_cfg(tmp_path / "b4", prior, task="dodgeball", init_from=str(start), iterations=3), MismatchError,
         "observations"),
        # iterations count the parent's: a branch ending where its parent stopped would train nothing
        (_cfg(tmp_path / "b5", prior, init_from=str(start), iterations=2), ConfigError, "iteration 2.*past 2"),
    ]
    for cfg, error, words in cases:
        with pytest.raises(error, match=words) as info:
            train(cfg)
        assert "init_from" in str(info.value) or "nope" in str(info.value) or "policy" in str(info.value)
        assert RunDir(cfg.out).list_checkpoints() == []  # nothing trained on a refused start


def test_init_from_is_a_config_key(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text(f'out = "{tmp_path / "run"}"\ninit_from = "runs/train/x/checkpoints/best.safetensors"\n')
    assert load_trainer_config(p).init_from == "runs/train/x/checkpoints/best.safetensors"
    with pytest.raises(Exception, match="init_from"):
        load_trainer_config(p, ["init_from=3"])


def test_a_queued_branch_is_checked_when_queued(tmp_path, parent):
    from core.jobs.queue import JobSpec
    from core.jobs.worker import check_job

    run_a, _, prior = parent
    check_job(JobSpec(task="target_speed", prior=str(prior), extra={"init_from": str(run_a.best_path)}))
    with pytest.raises(DataError, match="gone.safetensors"):
        check_job(JobSpec(task="target_speed", prior=str(prior), extra={"init_from": str(tmp_path / "gone.safetensors")}))
    with pytest.raises(ConfigError, match="past 2"):  # it would end where the parent stopped
        check_job(JobSpec(task="target_speed", prior=str(prior), iterations=2,
                          extra={"init_from": str(run_a.checkpoint_path(2))}))


def test_a_job_branches_from_a_checkpoint_with_its_runs_settings(tmp_path, parent):
    from core.jobs.experiments import BRANCH_ITERATIONS, spec_from_checkpoint
    from core.jobs.worker import check_job, trainer_config

    run_a, cfg_a, prior = parent
    spec = spec_from_checkpoint(run_a.checkpoint_path(2))
    assert spec.title == "parent_from_2" and spec.iterations == 2 + BRANCH_ITERATIONS
    assert (spec.task, spec.prior, spec.num_envs, spec.seed) == ("target_speed", str(prior), 8, 0)
    # Only what the run chose beside the trainer's defaults comes along, the branch point with it.
    assert spec.extra["init_from"] == str(run_a.checkpoint_path(2).resolve())
    assert spec.extra["ppo"] == {"actor_hidden": [32, 32], "critic_hidden": [32, 32]}
    assert spec.extra["reward"] == "smp" and "threads" in spec.extra and "update_threads" not in spec.extra
    check_job(spec)
    # The worker's config of that job trains the branch.
    out = tmp_path / "job"
    cfg = TrainerConfig.from_dict({**trainer_config(spec, out), "iterations": 3})
    assert train(cfg).iteration == 3
    run = RunDir(out)
    assert [r["iteration"] for r in run.metrics()] == [1, 2, 3]
    ev = next(e for e in run.events() if e["event"] == "warm_started")
    assert ev["changed"] == [] and ev["inherited_rows"] == 2  # the same settings: a plain continuation
    with pytest.raises(DataError, match="prior.safetensors"):
        spec_from_checkpoint(prior)


@pytest.mark.gl
def test_the_checkpoint_browser_branches_a_checkpoint_into_the_queue(qtbot, tmp_path, parent, monkeypatch):
    from PySide6.QtCore import QItemSelectionModel
    from PySide6.QtWidgets import QDialog

    from app.panels import job_dialog
    from app.studio import make_window, studio_settings

    run_a, _, _ = parent
    w = make_window(studio_settings(tmp_path / "studio.ini"), tmp_path / "runs")
    qtbot.addWidget(w)
    panel = w.checkpoints
    panel.set_root(run_a.path.parent)
    panel.tree.expandAll()
    panel.tree.clearSelection()
    assert not panel.branch_button.isEnabled()  # nothing to branch from
    shown = {}

    def run_dialog(dlg):  # the real dialog, as a user would see it, accepted as it was filled
        shown.update(title=dlg.windowTitle(), iterations=dlg.iterations.value(), task=dlg.task.currentText(),
                     note=dlg.experiment_note.toPlainText())
        dlg.accept()  # closes only on a job its worker will take (check_job)
        shown["result"] = dlg.result()
        return dlg.result()

    monkeypatch.setattr(job_dialog.JobDialog, "exec", run_dialog)
    tree = panel.tree
    for it in panel.checkpoint_items():
        if it.text(0) == "iter 2" and it.parent().text(0) == "parent":
            tree.selectionModel().select(tree.indexFromItem(it), QItemSelectionModel.SelectionFlag.ClearAndSelect
                                         | QItemSelectionModel.SelectionFlag.Rows)
    assert panel.branch_button.isEnabled()
    panel.branch_button.click()
    assert shown["result"] == QDialog.DialogCode.Accepted
    assert shown["task"] == "target_speed" and shown["iterations"] == 1002
    assert "init_from" in shown["note"] and "A branch of parent at its iteration 2" in shown["note"]
    jobs = w.queue_panel.queue.jobs
    assert len(jobs) == 1 and jobs[0].spec.extra["init_from"].endswith("iter_000002.safetensors")
    w.close()
