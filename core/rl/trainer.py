"""The training loop: rollout, one batched prior-reward call, returns, PPO update, logging.

Architecture: ``train(cfg, callback)`` is a library call with no Qt and no printing. Per
iteration it collects ``rollout_steps`` steps from every env, scores all the rollout's prior
windows (each ending at the post-step state) in ONE call to the reward model, mixes
r = w_prior r_prior + w_task r_task, computes GAE/TD(lambda) with the env's terminal flags
(fall -> 0, timeout -> V(final_obs)), updates PPO, appends a row to ``metrics.jsonl`` and
calls ``callback(row)``; a False return stops the run (checkpoint written). Checkpoints go to
the run folder every ``checkpoint_every`` iterations; rerunning with the same ``out``
resumes from the newest one and continues the iteration count, the envs stepping on from where
the checkpoint left them (older checkpoints: fresh episodes). A fresh run with ``init_from`` starts
from another run's checkpoint instead (``Trainer.warm_start``).
A non-finite update is undone from an in-memory copy of the last good state and logged; the
run fails after ``max_rollbacks`` in a row. Broken weights are never saved.
"""
from __future__ import annotations

import copy
import math
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from core.code_version import code_version
from core.errors import DataError, MismatchError, SMPError
from core.files import atomic_write_text
from core.jobs.run_dir import RunDir, dumps
from core.rl import checkpoint as ckpt
from core.rl.config import RESUME_SAFE, TrainerConfig
from core.rl.ppo import PPO, Batch, compute_gae
from core.rl.rewards import RewardModel, build_reward
from core.torch_cpu import denormals_flushed, torch_threads

Callback = Callable[[dict], bool | None]


class TrainingError(SMPError, RuntimeError):
    """Training cannot go on (e.g. the update stays non-finite after rollbacks)."""


@dataclass
class TrainResult:
    run_dir: RunDir
    iteration: int
    stopped: bool
    last_metrics: dict | None


def build_env(cfg: TrainerConfig, num_envs: int | None = None, seed: int | None = None):
    from core.sim.vec_env import VecEnv

    return VecEnv(num_envs or cfg.num_envs, task=cfg.task, task_config=cfg.task_config or None,
                  seed=cfg.seed if seed is None else seed, substeps=cfg.substeps, timestep=1.0 / (30 * cfg.substeps),
                  num_threads=cfg.threads, episode_seconds=cfg.episode_seconds, global_obs=cfg.global_obs)


def reference_init(cfg: TrainerConfig, env):
    """An env ``state_init`` for RSI from the config's motion dataset."""
    from core.motion.library import load_library
    from core.sim.state_init import reference_states

    lib = load_library(cfg.motion_dataset, env.spec)
    nq, nv = env.scene.char_nq, env.scene.char_nv
    return lambda ids, rng: reference_states(lib, rng, len(ids), nq, nv)


def _with_defaults(saved: dict, path) -> dict:
    """A saved run's config with settings added since it was written filled in by their defaults,
    so that a new setting which keeps the old behaviour by default does not block resuming."""
    try:
        return TrainerConfig.from_dict(saved, str(path)).to_dict()
    except SMPError:
        return saved


class EpisodeTracker:
    """Per-env running sums; collects finished episodes' returns and lengths."""

    def __init__(self, n: int):
        self.ret = np.zeros(n)
        self.task = np.zeros(n)
        self.len = np.zeros(n, dtype=np.int64)
        self.done_ret: list[float] = []
        self.done_task: list[float] = []
        self.done_len: list[int] = []

    def add(self, total: np.ndarray, task: np.ndarray, done: np.ndarray) -> None:
        self.ret += total
        self.task += task
        self.len += 1
        for i in np.flatnonzero(done):
            self.done_ret.append(float(self.ret[i]))
            self.done_task.append(float(self.task[i] / max(self.len[i], 1)))
            self.done_len.append(int(self.len[i]))
            self.ret[i] = self.task[i] = self.len[i] = 0

    def pop(self) -> dict:
        out = {"episodes": len(self.done_len),
               "mean_return": float(np.mean(self.done_ret)) if self.done_ret else None,
               "mean_task_return": float(np.mean(self.done_task)) if self.done_task else None,
               "episode_length": float(np.mean(self.done_len)) if self.done_len else None}
        self.done_ret, self.done_task, self.done_len = [], [], []
        return out


class Trainer:
    def __init__(self, cfg: TrainerConfig):
        self._created = time.perf_counter()
        self._setup_seconds = 0.0  # building the run and (re)starting it, counted in the next row
        self.cfg = cfg
        torch.set_num_threads(cfg.torch_threads)
        self.run = RunDir(cfg.out)
        self.env = build_env(cfg)
        self.gsi = None
        # Fresh networks (the policy, the value, an AMP discriminator) draw their first weights from
        # torch's global generator. Seeding it here makes the run's seed decide them, not whatever the
        # process did before; the caller's generator state is restored afterwards.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.reward_model: RewardModel = build_reward(cfg, self.env)
            if cfg.state_init == "reference":
                self.env.state_init = reference_init(cfg, self.env)
            elif cfg.state_init == "gsi":
                from core.prior.gsi import GSIBuffer

                inner = self.reward_model.inner
                self.gsi = GSIBuffer.for_env(inner.prior, self.env, eps_fn=inner.eps_fn, size=cfg.gsi_size,
                                             seed=cfg.seed)
                self.env.state_init = self.gsi
            self.ppo = PPO(self.env.obs_size, self.env.num_actions, cfg.ppo, rest_action=self.env.spec.rest_action)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.iteration = 0
        self.samples = 0
        self.resumed_obs: np.ndarray | None = None
        self.best_score = -np.inf
        self.nonfinite_updates = 0
        self.consecutive_bad = 0
        self.rollout_nonfinite_obs = 0
        self.tracker = EpisodeTracker(self.env.num_envs)
        self.recipe, self.recipe_hash = self._recipe()
        inner = getattr(self.reward_model, "inner", None)  # the SMP reward's prior, whatever file or recipe named it
        self.prior_fingerprint = inner.prior.fingerprint() if inner is not None and hasattr(inner, "prior") else None
        self.scorer = None
        if cfg.overlap_reward and getattr(self.reward_model, "overlappable", False):
            self.scorer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="smp-reward")
        # Slices of at least reward_chunk windows: smaller denoiser calls cost more per window.
        self.slice_steps = max(1, -(-cfg.reward_chunk // self.env.num_envs))

    def _recipe(self):
        if not self.cfg.recipe:
            return None, None
        from core.prior.recipe import Recipe

        r = Recipe.load(self.cfg.recipe)
        return r.to_dict(), r.content_hash()

    # --- checkpoints -------------------------------------------------------------------
    def header(self) -> dict:
        meta, _ = self.reward_model.state()
        return {"iteration": self.iteration, "samples": self.samples, "config": self.cfg.to_dict(),
                "obs_size": self.env.obs_size, "act_size": self.env.num_actions, "task": self.cfg.task,
                "reward_state": meta, "env_rng": self.env._rng.bit_generator.state,
                "recipe": self.recipe, "recipe_hash": self.recipe_hash, "best_score": self.best_score,
                "nonfinite_updates": self.nonfinite_updates, "saved_at": time.time(),
                "gsi": self.gsi.position() if self.gsi is not None else None,
                "prior_fingerprint": self.prior_fingerprint}

    def rollout_state(self) -> dict[str, torch.Tensor]:
        """Where the envs and their unfinished episodes are, for the checkpoint: a resumed run steps
        on from here instead of starting fresh episodes."""
        arrays = {f"env.{k}": v for k, v in self.env.snapshot().items()}
        arrays |= {"tracker.ret": self.tracker.ret, "tracker.task": self.tracker.task, "tracker.len": self.tracker.len}
        return {k: torch.from_numpy(np.array(v)) for k, v in arrays.items()}  # a copy; 0-d stays 0-d

    def _restore_rollout(self, path, header: dict) -> np.ndarray | None:
        """The envs, episode sums and GSI buffer as the checkpoint left them, and the observations
        to go on from; None for a checkpoint written before rollout states were saved."""
        snap = {k: v.numpy() for k, v in ckpt.load_rollout_state(path).items()}
        if not snap:
            return None
        try:
            sums = {k: snap[f"tracker.{k}"] for k in ("ret", "task", "len")}
            for k, a in sums.items():
                if a.shape != getattr(self.tracker, k).shape:
                    raise ValueError(f"tracker.{k} has shape {a.shape}, expected {getattr(self.tracker, k).shape}")
            obs = self.env.restore({k[4:]: v for k, v in snap.items() if k.startswith("env.")})
        except (KeyError, ValueError, TypeError) as exc:
            # Written by a version whose envs or tasks kept other state: the run goes on, from fresh episodes.
            self.run.log(f"{path}: its rollout state does not fit this version ({type(exc).__name__}: {exc}); "
                         f"resuming with fresh episodes")
            self.run.event("rollout_not_restored", checkpoint=str(path), reason=f"{type(exc).__name__}: {exc}")
            return None
        for k, a in sums.items():
            setattr(self.tracker, k, a.copy())
        if self.gsi is not None and header.get("gsi"):
            try:
                self.gsi.restore(header["gsi"])
            except ValueError as exc:
                raise DataError(path, f"the checkpoint's GSI position does not fit this run ({exc})") from None
        return obs

    def save(self, score: float | None) -> None:
        if not all(torch.isfinite(v).all() for v in self.ppo.net.state_dict().values() if v.is_floating_point()):
            self.run.log(f"iteration {self.iteration}: weights are not finite; checkpoint NOT written")
            return
        _, tensors = self.reward_model.state()
        is_best = score is not None and score > self.best_score
        if is_best:
            self.best_score = float(score)
        path = self.run.checkpoint_path(self.iteration)
        rollout = self.rollout_state()
        ckpt.save_checkpoint(path, self.ppo.state(), self.header(), self.gen.get_state(), tensors, rollout)
        if is_best:  # no rollout state: a resume never starts from the best checkpoint
            ckpt.save_checkpoint(self.run.best_path, self.ppo.state(), self.header(), self.gen.get_state(), tensors)
        self.run.prune_checkpoints(self.cfg.keep_checkpoints)
        self.run.event("checkpoint_written", iteration=self.iteration, path=str(path), best=is_best)

    def resume(self, path) -> None:
        header, st, rng, tensors = ckpt.load_checkpoint(path)
        missing = [k for k in ("config", "reward_state", "env_rng", "iteration", "samples") if k not in header]
        if missing:
            raise DataError(path, f"checkpoint header lacks {missing}; not a resumable training checkpoint")
        old = {k: v for k, v in _with_defaults(header["config"], path).items() if k not in RESUME_SAFE}
        new = {k: v for k, v in self.cfg.to_dict().items() if k not in RESUME_SAFE}
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        if diff:
            raise MismatchError(f"{self.run.path} holds a run with different settings ({', '.join(diff)}); "
                                f"use another 'out' folder to start a new run, or restore those settings to resume")
        self.ppo.load_state(st)
        self.gen.set_state(rng)
        try:
            self.reward_model.load_state(header["reward_state"], tensors)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise DataError(path, f"the checkpoint's reward state does not load ({type(exc).__name__}: {exc})") from None
        self.env._rng.bit_generator.state = header["env_rng"]
        self.iteration, self.samples = int(header["iteration"]), int(header["samples"])
        self.best_score = float(header["best_score"]) if header.get("best_score") is not None else -np.inf
        self.nonfinite_updates = int(header.get("nonfinite_updates", 0))
        self.resumed_obs = self._restore_rollout(path, header)
        was = header.get("prior_fingerprint")
        if was and self.prior_fingerprint and was != self.prior_fingerprint:
            # The same path, other weights (a prior folder that trained on, say): it goes on, but says so.
            self.run.log(f"{path}: the prior has changed since this checkpoint (fingerprint {was} -> "
                         f"{self.prior_fingerprint}); the reward from here on is the new prior's")
            self.run.event("prior_changed", iteration=int(header["iteration"]), was=was, now=self.prior_fingerprint)
        self.run.truncate_metrics(self.iteration)
        self.run.event("resumed", iteration=self.iteration, checkpoint=str(path))

    # --- one iteration -----------------------------------------------------------------
    def warm_start(self, path: Path) -> None:
        """Start this fresh run from another run's checkpoint (``cfg.init_from``): its networks,
        optimizer states (at this config's rates), observation normalizer and counts, and the reward's
        running normalizer when the reward and its prior (and an AMP discriminator's settings) are the
        same. The envs start fresh episodes; the GSI buffer and the random streams (action noise, the
        reward's noise) are this run's own, from its seed."""
        cfg = self.cfg
        header, st, _, tensors = ckpt.load_branch_point(path, cfg.iterations)
        if (header["obs_size"], header["act_size"]) != (self.env.obs_size, self.env.num_actions):
            raise MismatchError(f"{path}: init_from: its policy takes {header['obs_size']} observations and gives "
                                f"{header['act_size']} actions, but this run's env ({cfg.task}) has "
                                f"{self.env.obs_size} and {self.env.num_actions}")
        parent = _with_defaults(header["config"], path)
        parent_ppo = parent.get("ppo") if isinstance(parent.get("ppo"), dict) else {}
        mine, theirs = self.ppo.net.state_dict(), st["net"]
        if any(k not in theirs or tuple(theirs[k].shape) != tuple(v.shape) for k, v in mine.items()):
            sizes = {k: (parent_ppo.get(k), list(getattr(cfg.ppo, k))) for k in ("actor_hidden", "critic_hidden")}
            raise MismatchError(f"{path}: init_from: its networks have other sizes than this run's "
                                f"(parent, this run: {sizes}); set this run's ppo.actor_hidden and "
                                "ppo.critic_hidden to the parent's")
        kept = []
        if parent_ppo.get("optimizer") == cfg.ppo.optimizer:
            self.ppo.load_state(st)
            kept.append("optimizer states")
        else:  # SGD's momentum is not Adam's moments: the networks come over, the optimizers start fresh
            self.ppo.net.load_state_dict(theirs)
        with torch.no_grad():  # this config's action std and rates, not the parent's
            self.ppo.net.log_std.fill_(math.log(cfg.ppo.action_std))
        for opt, lr in ((self.ppo.actor_opt, cfg.ppo.actor_lr), (self.ppo.critic_opt, cfg.ppo.critic_lr)):
            for g in opt.param_groups:
                g["lr"] = lr
                if "momentum" in g:  # SGD's, as this config sets it
                    g["momentum"] = cfg.ppo.momentum
        ours = self.cfg.to_dict()
        same_reward = (header.get("prior_fingerprint") == self.prior_fingerprint
                       and all(parent.get(k) == ours.get(k)
                               for k in ("reward", "discriminator", "motion_dataset", "amp")))
        if same_reward:
            # The parent's normalizer (and an AMP discriminator with its replay), this run's random streams.
            fresh_meta, fresh_tensors = self.reward_model.state()
            meta = dict(header["reward_state"]) if isinstance(header.get("reward_state"), dict) else {}
            if "rng" in fresh_meta:
                meta["rng"] = fresh_meta["rng"]
            tensors = {**tensors, **{k: v for k, v in fresh_tensors.items() if k == "rng" or k.endswith("noise_rng")}}
            try:
                self.reward_model.load_state(meta, tensors)
                kept.append("the reward's state (the SMP normalizer, an AMP discriminator and its replay)")
            except (KeyError, TypeError, ValueError, RuntimeError, SMPError) as exc:
                raise DataError(path, f"init_from: the checkpoint's reward state does not load "
                                f"({type(exc).__name__}: {exc})") from None
        self.iteration, self.samples = int(header["iteration"]), int(header["samples"])
        if not same_reward:  # a trained policy under a fresh reward: said, since its first iterations show it
            self.run.log(f"{path}: the reward's state starts fresh (another reward, prior or AMP settings than the "
                         f"parent's): the SMP normalizer re-learns its scale, an AMP discriminator trains from scratch")
        inherited = self._inherit_metrics(path)
        changed = sorted(k for k in set(parent) | set(ours)
                         if k not in RESUME_SAFE and k != "init_from" and parent.get(k) != ours.get(k))
        self.run.log(f"started from {path} at iteration {self.iteration} (networks, observation normalizer"
                     f"{''.join(', ' + k for k in kept)}); {inherited} metrics rows inherited; settings changed: "
                     f"{', '.join(changed) or 'none'}")
        self.run.event("warm_started", iteration=self.iteration, checkpoint=str(path), inherited_rows=inherited,
                       changed=changed, kept=kept)

    def _inherit_metrics(self, path: Path) -> int:
        """Copy the parent run's metrics rows up to the start iteration into this run's metrics.jsonl
        (the checkpoint's run folder is the one above its ``checkpoints/``); how many were copied."""
        folder = path.parent.parent if path.parent.name == "checkpoints" else path.parent
        rows = [r for r in RunDir(folder).metrics() if isinstance(r.get("iteration"), int)
                and r["iteration"] <= self.iteration]
        if not rows or rows[-1]["iteration"] != self.iteration:
            self.run.log(f"{folder}: no metrics rows up to iteration {self.iteration} beside the checkpoint; this "
                         f"run's curves, samples and CPU hours count only its own iterations")
            return 0
        atomic_write_text(self.run.metrics_file, "".join(dumps(r) + "\n" for r in rows))
        return len(rows)

    def rollout(self, obs: np.ndarray):
        T, N = self.cfg.rollout_steps, self.env.num_envs
        net = self.ppo.net
        b_obs = torch.zeros((T, N, self.env.obs_size))
        b_act = torch.zeros((T, N, self.env.num_actions))
        b_logp, b_val = torch.zeros((T, N)), torch.zeros((T, N))
        b_mean = torch.zeros((T, N, self.env.num_actions))
        r_task = np.zeros((T, N))
        term, trunc = np.zeros((T, N), dtype=bool), np.zeros((T, N), dtype=bool)
        windows = np.zeros((T, N) + tuple(self.env.history.windows().shape[1:]), dtype=np.float32)
        final_obs = {}
        falls = 0
        self.rollout_nonfinite_obs = 0
        pending, sliced = [], 0  # futures of per-slice prior losses; steps handed out so far
        for t in range(T):
            obs = self._finite_obs(obs)
            o = torch.as_tensor(obs)
            a, logp, v, mean = net.act_with_mean(o, generator=self.gen)
            obs, r, te, tr, info = self.env.step(a.numpy())
            b_obs[t], b_act[t], b_logp[t], b_val[t], b_mean[t] = o, a, logp, v, mean
            r_task[t], windows[t] = r, info["windows"]
            term[t] = te | info["nonfinite"]  # a blown-up state is not worth bootstrapping
            trunc[t] = tr & ~info["nonfinite"]
            falls += int(info["fall"].sum())
            if trunc[t].any():
                final_obs[t] = (np.flatnonzero(trunc[t]), self._finite_obs(info["final_obs"][trunc[t]]))
            if self.scorer is not None and (t + 1 - sliced >= self.slice_steps or t == T - 1):
                chunk = windows[sliced:t + 1].reshape((-1,) + windows.shape[2:])  # time-major, as flattened later
                seed = self.reward_model.slice_seed()
                pending.append((self.scorer.submit(self._losses_flushed, chunk, seed), chunk, seed))
                sliced = t + 1
        obs = self._finite_obs(obs)
        with torch.no_grad():
            last_v = net.value(torch.as_tensor(obs))
            next_v = torch.cat([b_val[1:], last_v[None]], 0)
            for t, (ids, fo) in final_obs.items():
                next_v[t, torch.as_tensor(ids)] = net.value(torch.as_tensor(fo))
        next_v[torch.as_tensor(term)] = 0.0
        roll = dict(obs=b_obs, act=b_act, logp=b_logp, val=b_val, mean=b_mean, next_v=next_v, r_task=r_task,
                    term=term, trunc=trunc, windows=windows, falls=falls, pending_losses=pending)
        return obs, roll

    def _losses_flushed(self, chunk: np.ndarray, seed: int) -> np.ndarray:
        """The prior's losses of one rollout slice. A thread inherits its creator's setting, so the
        worker flushes when ``run_loop`` starts it; not when anything else started it first."""
        with denormals_flushed():
            return self.reward_model.losses(chunk, seed)

    def _gather_losses(self, pending: list) -> np.ndarray:
        """The slices' losses in rollout order. Once the simulation is done, its cores are free: the
        slices the reward thread has not started yet are taken back from the end of its queue and
        scored here, beside it, so the wait uses two cores instead of one. Each slice's noise comes
        from its own seed, so who scores it changes nothing."""
        out: list = [None] * len(pending)
        for i in range(len(pending) - 1, -1, -1):
            future, chunk, seed = pending[i]
            if future.cancel():  # not started: it will not be, so it is ours
                out[i] = self._losses_flushed(chunk, seed)
        for i, (future, _, _) in enumerate(pending):
            if out[i] is None:
                out[i] = future.result()
        return np.concatenate(out, axis=0)

    def _finite_obs(self, obs: np.ndarray) -> np.ndarray:
        """Observations with NaN/inf entries zeroed (counted per rollout): a non-finite value must
        never reach the policy (NaN actions), the observation normalizer or a saved checkpoint."""
        bad = ~np.isfinite(obs).all(axis=-1)
        if bad.any():
            self.rollout_nonfinite_obs += int(bad.sum())
            obs = np.where(np.isfinite(obs), obs, 0.0).astype(obs.dtype, copy=False)
        return obs

    def iterate(self, obs: np.ndarray) -> tuple[np.ndarray, dict]:
        cfg, T, N = self.cfg, self.cfg.rollout_steps, self.env.num_envs
        t0 = time.perf_counter()
        obs, roll = self.rollout(obs)
        t1 = time.perf_counter()
        flat_w = roll["windows"].reshape((T * N,) + roll["windows"].shape[2:])
        if roll["pending_losses"]:
            losses = self._gather_losses(roll["pending_losses"])
            r_prior, prior_stats = self.reward_model.rewards(flat_w, losses=losses)
        else:
            r_prior, prior_stats = self.reward_model.rewards(flat_w)
        r_prior = np.asarray(r_prior, dtype=np.float64).reshape(T, N)
        t2 = time.perf_counter()
        total = cfg.prior_weight * r_prior + cfg.task_weight * roll["r_task"]
        for t in range(T):
            self.tracker.add(total[t], roll["r_task"][t], roll["term"][t] | roll["trunc"][t])
        rewards = torch.as_tensor(total, dtype=torch.float32)
        dones = torch.as_tensor(roll["term"] | roll["trunc"], dtype=torch.float32)
        adv, targets = compute_gae(rewards, roll["val"], roll["next_v"], dones, cfg.ppo.gamma, cfg.ppo.lam)
        batch = Batch(obs=roll["obs"].reshape(T * N, -1), actions=roll["act"].reshape(T * N, -1),
                      logp=roll["logp"].reshape(-1), advantages=adv.reshape(-1), targets=targets.reshape(-1),
                      mean_old=roll["mean"].reshape(T * N, -1))
        snapshot = copy.deepcopy(self.ppo.state())
        finite_inputs = bool(torch.isfinite(batch.advantages).all() and torch.isfinite(batch.targets).all())
        with torch_threads(cfg.update_threads):  # the sim's threads wait meanwhile
            stats = self.ppo.update(batch, N, self.gen) if finite_inputs else None
        bad = stats is None or stats.nonfinite
        if bad:
            self.ppo.load_state(snapshot)
            self.nonfinite_updates += 1
            self.consecutive_bad += 1
            self.run.event("nonfinite_update", iteration=self.iteration + 1, rolled_back=True,
                           consecutive=self.consecutive_bad)
            if self.consecutive_bad > cfg.max_rollbacks:
                raise TrainingError(f"the PPO update was non-finite {self.consecutive_bad} times in a row "
                                    f"(iteration {self.iteration + 1}); lower the learning rates or check the rewards")
        else:
            self.consecutive_bad = 0
            self.ppo.net.obs_norm.update(batch.obs)
        post = self.reward_model.after_update(flat_w)
        t3 = time.perf_counter()
        self.iteration += 1
        self.samples += T * N
        if cfg.state_init == "gsi" and self.iteration % cfg.gsi_every == 0:
            self.gsi.refresh()
        if cfg.state_init == "gsi" and cfg.gsi_prefetch:
            self.gsi.prefetch()  # the next refresh's states, sampled while the loop goes on (a no-op if under way)
        # the refresh is part of the iteration's cost (a quarter of the buffer by DDPM: ~5 s every 50
        # iterations of the CPU target-speed runs, ~9 % of their time), so sps and the CPU hours count it
        t4 = time.perf_counter()
        row = {"iteration": self.iteration, "samples": self.samples, "sps": T * N / (t4 - t0),
               "time_rollout": t1 - t0, "time_reward": t2 - t1, "time_update": t3 - t2, "time_gsi": t4 - t3,
               "time_setup": self._setup_seconds,  # not in sps, which is the loop's rate
               **self.tracker.pop(),
               "reward_total_mean": float(total.mean()), "reward_task_mean": float(roll["r_task"].mean()),
               "reward_prior_mean": float(r_prior.mean()), "reward_prior_std": float(r_prior.std()),
               **prior_stats, **post, "falls": roll["falls"],
               "critic_loss": None if bad else stats.critic_loss, "actor_loss": None if bad else stats.actor_loss,
               "surrogate": None if bad else stats.surrogate, "bound_loss": None if bad else stats.bound_loss,
               "clip_frac": None if bad else stats.clip_frac, "kl": None if bad else stats.kl,
               "actor_lr": None if bad else stats.actor_lr, "update_skipped": bad,
               "nonfinite_updates": self.nonfinite_updates, "nonfinite_env_resets": int(self.env.nonfinite_resets),
               "nonfinite_rewards": int((~np.isfinite(total)).sum()), "nonfinite_obs": self.rollout_nonfinite_obs}
        self._setup_seconds = 0.0
        return obs, row

    def score(self, row: dict) -> float:
        """What ``best`` ranks by: mean per-step task reward, or the prior reward without a task."""
        return row["reward_task_mean"] if self.cfg.task_weight > 0 else row["reward_prior_mean"]

    # --- the loop ----------------------------------------------------------------------
    def run_loop(self, callback: Callback | None = None) -> TrainResult:
        """Train (or resume) to ``cfg.iterations``. Every entry point comes through here, so the run
        folder's lock and the flushed denormals are taken here: ``main.py train`` once called this
        directly and trained without either (its AMP discriminator's update went 0.3 -> 4.5 s an
        iteration as denormal weights built up)."""
        from core.files import folder_lock

        with ExitStack() as held:
            try:
                held.enter_context(folder_lock(self.cfg.out, "a policy training"))
            except BaseException:
                self._close()  # refused (another process trains here): the env this built goes too
                raise
            held.enter_context(denormals_flushed())
            return self._loop(callback)

    def _close(self) -> None:
        if self.gsi is not None:
            self.gsi.close()  # a refresh being sampled ahead stops: nothing of this run outlives it
        self.env.close()
        if self.scorer is not None:
            self.scorer.shutdown(wait=True, cancel_futures=True)

    def _loop(self, callback: Callback | None) -> TrainResult:
        cfg = self.cfg
        self.run.create()
        latest = self.run.latest_checkpoint()
        if latest is not None:
            self.resume(latest)
        else:
            for f in (self.run.metrics_file,):
                f.unlink(missing_ok=True)
            if cfg.init_from:
                from core.paths import resolve_project_path

                self.warm_start(resolve_project_path(cfg.init_from))  # found from any folder, as the prior is
        code = code_version()  # a seed decides a run together with the code: each start records which
        self.run.write_spec({"config": cfg.to_dict(), "obs_size": self.env.obs_size,
                             "act_size": self.env.num_actions, "recipe_hash": self.recipe_hash,
                             "torch": torch.__version__, "code": code, "prior_fingerprint": self.prior_fingerprint})
        self.run.event("started", iteration=self.iteration, target=cfg.iterations, code=code)
        # A resumed run steps on from where its envs were; one from an older checkpoint starts fresh
        # episodes (continuing the env RNG it saved).
        obs = self.resumed_obs if self.resumed_obs is not None else self.env.reset()[0]
        # What a start costs before its first iteration: the envs and the prior built, a resume's
        # checkpoint read and GSI states sampled again, a fresh run's first GSI fill (~16 s on the
        # CPU target-speed runs). The first row carries it, so the run's CPU hours include every start.
        self._setup_seconds = time.perf_counter() - self._created
        row, stopped = None, False
        try:
            while self.iteration < cfg.iterations:
                obs, row = self.iterate(obs)
                self.run.append_metrics(row)
                self.run.log(f"iter {row['iteration']} samples {row['samples']} sps {row['sps']:.0f} "
                             f"reward {row['reward_total_mean']:.4f} task {row['reward_task_mean']:.4f}")
                go = callback(row) if callback is not None else True
                stopped = go is False
                if stopped or self.iteration % cfg.checkpoint_every == 0 or self.iteration >= cfg.iterations:
                    if not row["update_skipped"]:
                        self.save(self.score(row))
                if stopped:
                    break
        except BaseException as exc:
            why = ("interrupted (Ctrl+C); the last checkpoint is kept: the same command resumes it"
                   if isinstance(exc, KeyboardInterrupt) else f"{type(exc).__name__}: {exc}")
            self.run.event("failed", iteration=self.iteration, message=why)
            raise
        finally:
            self._close()
        self.run.event("finished", iteration=self.iteration, reason="stopped" if stopped else "completed")
        return TrainResult(self.run, self.iteration, stopped, row)


def train(cfg: TrainerConfig, callback: Callback | None = None) -> TrainResult:
    """Train (or resume) the run in ``cfg.out``; ``callback(metrics_row) -> False`` stops it.

    Only one process may train into a run folder at a time (FolderBusyError otherwise).
    """
    return Trainer(cfg).run_loop(callback)
