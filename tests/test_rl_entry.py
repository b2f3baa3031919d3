"""Entering a training: config errors that name their file, the CLI's run folder lock, and
denormal floats flushed on every thread that trains (core/torch_cpu.py)."""
from __future__ import annotations

import pytest
import torch

from core.errors import ConfigError
from core.rl.config import load_trainer_config
from core.rl.trainer import train
from tests.test_rl import _cfg, tiny_prior  # noqa: F401  (tiny_prior is a fixture)


def _flushes_denormals() -> bool:
    return (torch.tensor([1e-39]) * 1.0).item() == 0.0  # 1e-39 is a float32 denormal


@pytest.fixture
def denormals_kept():
    torch.set_flush_denormal(False)
    assert not _flushes_denormals()
    yield
    torch.set_flush_denormal(False)


def test_training_and_evaluation_flush_denormals(tmp_path, denormals_kept, monkeypatch):
    """Denormal weights (dead units decaying under weight decay) made an AMP discriminator's forward
    20x slower in a long run; training and evaluation flush them to zero while they run, and leave
    the thread's default (off) behind, since a caller may depend on it (Hypothesis refuses to run)."""
    import core.rl.evaluate as E

    cfg = _cfg(tmp_path / "run", reward="none", iterations=2)
    seen = []
    train(cfg, callback=lambda row: seen.append(_flushes_denormals()))
    assert seen == [True, True]
    assert not _flushes_denormals()
    load_policy_seen = []
    real_load = E.load_policy
    monkeypatch.setattr(E, "load_policy", lambda p: (load_policy_seen.append(_flushes_denormals()), real_load(p))[1])
    E.evaluate(cfg.out, "latest", episodes=2, max_steps=5, write=False)
    assert load_policy_seen == [True] and not _flushes_denormals()


def test_the_cli_trains_with_denormals_flushed_on_both_threads_and_the_folder_locked(tmp_path, tiny_prior,
                                                                                      denormals_kept, monkeypatch,
                                                                                      capsys):
    """``main.py train`` (core.rl.cli) drives ``Trainer.run_loop`` itself, not ``train()``, and once
    trained without flushed denormals or the folder lock that way. The SMP reward thread starts with
    denormals kept, as every new thread does, and must flush them for its denoiser calls."""
    import threading

    from core.files import folder_lock
    from core.rl import cli
    from core.rl.trainer import Trainer

    cfg = _cfg(tmp_path / "run", prior=tiny_prior, overlap_reward=True)
    main_thread, reward_thread = [], []
    real_iterate, real_init = Trainer.iterate, Trainer.__init__

    def init(self, cfg):  # a thread inherits its creator's setting: start the reward worker outside any flush
        real_init(self, cfg)
        self.scorer.submit(lambda: None).result()
    monkeypatch.setattr(Trainer, "__init__", init)

    def iterate(self, obs):
        main_thread.append(_flushes_denormals())
        real_losses = self.reward_model.losses
        self.reward_model.losses = lambda w, seed=None: (reward_thread.append(
            (threading.current_thread() is not threading.main_thread(), _flushes_denormals())), real_losses(w, seed))[1]
        return real_iterate(self, obs)
    monkeypatch.setattr(Trainer, "iterate", iterate)
    with folder_lock(cfg.out, "a test"):
        assert cli.train_main(None, cfg.to_dict()) == 2
    assert "already" in capsys.readouterr().err and not main_thread
    assert cli.train_main(None, cfg.to_dict()) == 0
    # every slice flushed, on the reward thread or (the ones it had not started when the rollout
    # ended) on the trainer's own
    assert main_thread == [True, True] and reward_thread and all(flushed for _, flushed in reward_thread)
    assert any(on_worker for on_worker, _ in reward_thread)
    assert not _flushes_denormals()


def test_denormals_flushed_nests_and_restores(denormals_kept):
    from core.torch_cpu import denormals_flushed

    with denormals_flushed():
        with denormals_flushed():
            assert _flushes_denormals()
        assert _flushes_denormals()  # the inner block's end does not turn it off under the outer one
    assert not _flushes_denormals()
    with pytest.raises(RuntimeError):
        with denormals_flushed():
            raise RuntimeError("a failed training")
    assert not _flushes_denormals()


def test_config_errors_name_the_file_and_the_task_setting(tmp_path):
    """A bad value, a bad task setting or an unknown task: one error naming the config file, found
    when the config loads (before a prior, an env or a run folder is touched)."""
    cases = {"num_envs = 0\n": "num_envs must be a positive integer, got 0",
             'task_config = { contact_bodies = ["right_foot", "tail"] }\n':
                 "imitation.contact_bodies: 'tail' is not a body of the humanoid",
             "task_config = { speed = 3 }\n": r"task 'imitation' has no settings \['speed'\]",
             "task_config = { min_head_height = -1 }\n": "imitation.min_head_height must be a height >= 0"}
    for i, (line, message) in enumerate(cases.items()):
        path = tmp_path / f"bad{i}.toml"
        path.write_text(f'task = "imitation"\nreward = "none"\nout = "{tmp_path / "run"}"\n' + line)
        with pytest.raises(ConfigError, match=f"^{path}: {message}"):
            load_trainer_config(path)
    with pytest.raises(ConfigError, match=f"^{path}: unknown task 'jumping'; known tasks: carry"):
        load_trainer_config(path, ["task=jumping", "task_config={}"])
    path.write_text('task = "imitation"\nreward = "none"\n[ppo]\nactor_lr = -1\n')
    with pytest.raises(ConfigError, match=f"^{path}: ppo.actor_lr must be a positive number"):
        load_trainer_config(path)
