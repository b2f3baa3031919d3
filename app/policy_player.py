"""Plays a trained policy checkpoint in a one-env simulation, with its per-step rewards.

Architecture: no Qt. ``PolicyPlayer`` loads the policy (``core.rl.checkpoint.load_policy``),
rebuilds the run's env with one character (``core.rl.trainer.build_env`` from the config stored
in the checkpoint) and, when the run used the SMP reward, the reward model with the running
loss means saved in the checkpoint, so r_smp here is the reward the policy was trained on.
Each ``step()`` applies the deterministic action and returns a ``PlaybackSample`` (a
snapshot: qpos and the task's markers for the viewer, numbers for the plots). The caller owns
the clock. ``step()`` is ``compute_step()`` (the work: env, reward, heat; safe on a worker
thread) then ``deliver(sample)`` (``steps`` counts samples handed to the caller), so a window
that computes steps on a thread (``app.policy_stepper``) counts only what it has shown. ``restart()`` and ``start_like()`` put the episode back at a known initial state, so
two players (the checkpoint browser's side-by-side view) can start from the same one.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class PlaybackSample:
    step: int
    qpos: np.ndarray
    losses: tuple[float, ...] | None  # SDS loss per ensemble noise level
    r_smp: float | None
    r_task: float
    total: float
    done: bool
    body_heat: np.ndarray | None = None  # per-body SDS residual / running mean (about 1 = as the prior expects)
    markers: tuple = ()  # core.tasks.markers.Marker records of the task (targets, ball, box) after the step
    episode_step: int = 0  # steps since the episode (re)started; 0 right after a reset


class PolicyPlayer:
    def __init__(self, checkpoint: str | Path, seed: int = 0, with_prior: bool = True, torch_threads: int = 1):
        import torch

        # One env and one window per step: more threads only contend (5 ms vs 100+ ms a step on a
        # loaded 2-core machine). The GUI process never trains, so this process-wide setting is safe.
        torch.set_num_threads(torch_threads)

        from core.rl.checkpoint import load_checkpoint, load_policy
        from core.rl.config import TrainerConfig
        from core.rl.trainer import build_env

        self.path = Path(checkpoint)
        self.net, self.header = load_policy(self.path)
        cfg = TrainerConfig.from_dict(self.header["config"])
        cfg.threads = 1
        self.cfg = cfg
        self.env = build_env(cfg, num_envs=1, seed=seed)
        self.note = ""
        self.reward = None
        if with_prior and cfg.reward == "smp" and cfg.prior_weight > 0:
            try:
                from core.rl.rewards import build_reward

                model = build_reward(cfg, self.env)
                _, _, _, tensors = load_checkpoint(self.path)
                model.load_state(self.header.get("reward_state") or {}, tensors)
                self.reward = model.inner
            except Exception as exc:  # the prior may have moved; play without r_smp, say why
                self.note = f"r_smp not shown: {exc}"
        self._start_like_training(cfg, seed)
        self._torch = torch
        self.seed = seed
        self.steps = 0  # samples delivered to the caller
        self._computed = 0  # steps computed (one more than ``steps`` while a step is in flight)
        self.episode_steps = 0
        self.heat = True  # compute per-body SDS heat each step (the viewer's heat colouring)
        self.restart()

    def _start_like_training(self, cfg, seed: int) -> None:
        """Episodes start as they did in training: RSI from the run's clips or GSI from its prior.
        A policy shown from states it never trained from looks worse than it is. Without the clips
        or the prior (moved, or a clone without the corpus) it starts from the task's default, and
        ``note`` says so."""
        try:
            if cfg.state_init == "reference":
                from core.rl.trainer import reference_init

                self.env.state_init = reference_init(cfg, self.env)
            elif cfg.state_init == "gsi":
                from core.rl.evaluate import gsi_init

                self.env.state_init = gsi_init(cfg, self.env, seed, size=64)
        except Exception as exc:  # a missing dataset or prior must not stop playback
            self.note = (self.note + "; " if self.note else "") + f"starting from the default pose: {exc}"

    @property
    def timesteps(self) -> tuple[int, ...]:
        return tuple(self.reward.timesteps) if self.reward is not None else ()

    @property
    def task(self) -> str:
        return self.cfg.task

    @property
    def motion_dataset(self) -> str:
        """The run's motion dataset (TOML) or ""; the studio's ghost can show its clips."""
        return self.cfg.motion_dataset or ""

    def qpos(self) -> np.ndarray:
        return self.env.qpos(0)

    def markers(self) -> tuple:
        return tuple(self.env.markers(0))

    def restart(self, seed: int | None = None) -> None:
        """A new episode from the env's initial state for ``seed`` (default: this player's seed)."""
        self.obs, _ = self.env.reset(seed=self.seed if seed is None else seed)
        self.episode_steps = 0

    def character_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The character's (qpos, qvel) now, without the task's objects."""
        sc = self.env.scene
        row = self.env.states[0]
        q0, v0 = sc.qpos_index().start, sc.qvel_index().start  # the character comes first in qpos and qvel
        return row[q0:q0 + sc.char_nq].copy(), row[v0:v0 + sc.char_nv].copy()

    def start_like(self, other: "PolicyPlayer") -> bool:
        """Restart this episode from ``other``'s current character state; False if the characters differ.

        A plain restart already gives the same state when both runs share seed and initial-state
        rule, and then the task's goals match too; otherwise the character is put into
        ``other``'s state and the goals are this env's own.
        """
        from core.sim.state_init import InitStates

        q, v = other.character_state()
        self.restart()
        mine_q, mine_v = self.character_state()
        if q.shape != mine_q.shape or v.shape != mine_v.shape:
            return False
        if np.allclose(q, mine_q) and np.allclose(v, mine_v):
            return True
        self.obs = self.env.reset_to([0], InitStates(q[None], v[None]))
        return True

    def step(self) -> PlaybackSample:
        """One step, computed and delivered."""
        return self.deliver(self.compute_step())

    def deliver(self, sample: PlaybackSample) -> PlaybackSample:
        """Count ``sample`` as handed to the caller (``steps``)."""
        self.steps = max(self.steps, sample.step)
        return sample

    def compute_step(self) -> PlaybackSample:
        """Apply the policy's action for one control step and score it; ``steps`` is not counted here."""
        with self._torch.no_grad():
            a = self.net.mean_action(self._torch.as_tensor(self.obs)).numpy()
        self.obs, r, te, tr, info = self.env.step(a)
        self._computed += 1
        done = bool(te[0] or tr[0])
        self.episode_steps = 0 if done else self.episode_steps + 1
        losses, r_smp, heat = None, None, None
        if self.reward is not None:
            w = info["windows"]
            res = self.reward.residuals(w) if self.heat else None  # one denoiser pass for reward and heat
            out = self.reward(w, update=False, losses=None if res is None else res.mean(axis=(2, 3)))
            losses = tuple(float(v) for v in out.losses[0])
            r_smp = float(out.rewards[0])
            if res is not None:
                heat = self.reward.body_heat(w, self.env.spec, residuals=res)[0]
        r_task = float(r[0])
        total = self.cfg.prior_weight * (r_smp or 0.0) + self.cfg.task_weight * r_task
        return PlaybackSample(self._computed, self.env.qpos(0), losses, r_smp, r_task, float(total), done, heat,
                              self.markers(), self.episode_steps)

    def close(self) -> None:
        self.env.close()
