"""Evaluate a trained policy: deterministic actions, task returns, success, DTW tracking error.

As the reference's test mode (FACTS section 9): mean actions, episodes starting as training
did (RSI from the run's clips, GSI from its prior, else the task's default), run until every env has
finished at least ceil(episodes / num_envs) episodes, and count only the task reward (the
prior's reward is a training signal). The normalized task return is an episode's task return
divided by the most it could earn, one per step of the full episode length (task rewards are in
[0, 1]), averaged over episodes: 1.0 = perfect to the time limit, and an episode cut short by a
fall earns nothing for the time it did not live. (The per-step mean over the steps lived, which
does not punish falling, is reported beside it as ``task_reward_per_step``.) For tasks
with a success test (getup, carry) it reports the fraction of episodes that end in success
and the fraction that ever succeed. For imitation with a reference clip it reports the
DTW-aligned body-position error (``core.rl.dtw``) of each env's first episode, and beside it
``dtw_standing_still``: what holding the rest pose for as long scores. Given a style
classifier (``core.eval.style_classifier``), it reports the style accuracy: the fraction of the
policy's feature windows (the windows the SMP reward scores, every ``STYLE_STRIDE`` steps, none
that reaches back past a reset) that the classifier labels with the run's style. For a run
trained with the SMP reward it reports what that reward pays the policy for, by speed
(``core.eval.reward_by_speed``: the same windows binned still / slow / moving, each bin's share,
SDS loss and reward under the run's running means). For a task whose goal is a speed (target
speed, steering) it reports the speed reached and the task reward by goal speed
(``core.eval.speed_tracking``), and for every task the share of episodes that fell within their
first second (``fall_within_1s_rate``: start states the policy cannot carry on from). Results go
to ``<run>/eval.json`` (atomic write) and one more line of ``<run>/evals.jsonl``, the run's history.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from core.errors import ConfigError, DataError, MismatchError
from core.eval.speed_tracking import SpeedTracking
from core.jobs.run_dir import RunDir
from core.rl.checkpoint import load_policy
from core.rl.config import TrainerConfig
from core.rl.dtw import tracking_error
from core.torch_cpu import denormals_flushed
from core.values import is_int


def resolve_checkpoint(run: RunDir, which: str = "best") -> Path:
    """"best", "latest" (or "last") or a path; "best" falls back to the newest checkpoint."""
    if which not in ("best", "latest", "last"):
        return Path(which)
    if which == "best" and run.best_path.exists():
        return run.best_path
    last = run.latest_checkpoint()
    if last is None:
        raise DataError(run.path, "the run has no checkpoints yet")
    return last


STYLE_STRIDE = 3  # steps between the windows a style classifier judges (neighbours share 9 of 10 frames)


def run_style(cfg: TrainerConfig) -> str | None:
    """The style a run was trained towards: its recipe's, when the recipe is one whole-body style part
    (a config refuses ``style`` beside a recipe), else its ``style``; None for an unconditional run
    or a composition (masked parts have no single style to judge)."""
    if cfg.recipe:
        from core.prior.recipe import Recipe

        root = Recipe.load(cfg.recipe).root
        return root["style"] if root.get("kind") == "style" else None
    return cfg.style or None


def _style_judge(cfg: TrainerConfig, checkpoint: Path, classifier_path, style: str | None, env):
    """The loaded classifier and the style to judge, checked before any episode runs."""
    from core.errors import MismatchError
    from core.eval.style_classifier import StyleClassifier

    clf = StyleClassifier.load(classifier_path)
    want = style or run_style(cfg)
    if want is None:
        raise ConfigError(f"{checkpoint}: the run was not trained towards one style (no 'style', and no recipe "
                          "that is one style part); pass the style to judge (--style)")
    if want not in clf.styles:
        raise DataError(classifier_path, f"the classifier does not know the style {want!r}; it knows: "
                        f"{', '.join(clf.styles)}")
    shape = (env.history.window, env.history.num_features)
    if (clf.window, clf.channels) != shape:
        raise MismatchError(f"{classifier_path}: the classifier reads windows of {clf.window} x {clf.channels} "
                            f"features, this run's character makes {shape[0]} x {shape[1]}")
    if clf.frame != env.feature_layout.frame:
        raise MismatchError(f"{classifier_path}: the classifier was trained on '{clf.frame}'-frame windows, this run "
                            f"makes '{env.feature_layout.frame}'-frame ones (global_obs = {str(env.global_obs).lower()})")
    return clf, want


def _reference_clip(cfg: TrainerConfig, spec):
    if not cfg.motion_dataset:
        return None
    from core.motion.library import load_library

    lib = load_library(cfg.motion_dataset, spec)
    return lib.clips[0].motion.body_states(spec)


def _standing_still_error(cfg: TrainerConfig, ref, lengths: list[int], seed: int) -> float | None:
    """The tracking error of a character that only holds the rest pose (PD targets at rest, from the
    default standing state), over each of the policy's episode ``lengths`` in turn and averaged as
    the policy's errors are: the score of not imitating at all, beside which a policy's error reads
    (for a slow, small motion the two are close). None if standing still ends the episode at once."""
    from core.rl.trainer import build_env

    env = build_env(cfg, num_envs=1, seed=seed)
    try:
        env.reset(seed=seed)
        hold = env.spec.rest_action[None].astype(np.float32)
        pos, rot = [], []
        for _ in range(max(lengths)):
            _, _, term, trunc, _ = env.step(hold)
            if term[0] or trunc[0]:
                break
            pos.append(env.frame.body_pos[0].copy())
            rot.append(env.frame.body_rot[0].copy())
    finally:
        env.close()
    errs = [tracking_error(np.stack(pos[:n]), np.stack(rot[:n]), *ref) for n in lengths if min(n, len(pos)) >= 2]
    return float(np.mean(errs)) if errs else None


def gsi_init(cfg: TrainerConfig, env, seed: int, size: int = 256):
    """A GSI buffer from the run's prior and recipe (as the trainer builds it), ``size`` windows."""
    from core.prior.gsi import GSIBuffer
    from core.rl.rewards import load_checked_prior, prior_path, smp_eps_fn

    prior = load_checked_prior(prior_path(cfg), env)
    return GSIBuffer.for_env(prior, env, eps_fn=smp_eps_fn(cfg, prior, env), size=size, seed=seed)


def _run_reward(cfg: TrainerConfig, header: dict, env):
    """The run's SMP reward as the checkpoint left it (its running loss means), or None with the
    reason when the run has no SMP reward or its prior cannot be loaded (the rest still counts)."""
    if cfg.reward != "smp":
        return None, None
    from core.errors import SMPError
    from core.rl.rewards import build_reward

    try:
        model = build_reward(cfg, env)
        state = header.get("reward_state")
        if state:
            model.load_state(state, {})
    except (SMPError, OSError) as exc:
        return None, f"skipped: {exc}"
    except (KeyError, TypeError, ValueError) as exc:  # a reward state this version cannot read
        return None, f"skipped: the checkpoint's reward state does not fit the run's reward ({exc!r})"
    return model, None


@denormals_flushed()
def evaluate(run_dir: str | Path, checkpoint: str = "best", episodes: int = 32, num_envs: int | None = None,
             seed: int = 12345, max_steps: int | None = None, dtw_envs: int = 4, write: bool = True,
             style_classifier: str | Path | None = None, style: str | None = None) -> dict:
    """Evaluate a run's checkpoint (see the module docstring); ``style_classifier`` (a saved
    ``StyleClassifier``) adds the style accuracy for ``style`` (default: the run's own style)."""
    from core.rl.trainer import build_env, reference_init

    if not is_int(episodes) or episodes < 1:
        raise ConfigError(f"--episodes must be a whole number of episodes >= 1, got {episodes!r}")
    if not Path(run_dir).is_dir():
        raise DataError(run_dir, "no such run folder" if not Path(run_dir).exists() else
                        "not a run folder (it is a file); give the folder a training wrote (runs/train/NAME)")
    run = RunDir(run_dir)
    path = resolve_checkpoint(run, checkpoint)
    net, header = load_policy(path)
    cfg = TrainerConfig.from_dict(header["config"], str(path))
    if style is not None and style_classifier is None:
        raise ConfigError("a style to judge (--style) needs a style classifier (--style-classifier)")
    styled: list[np.ndarray] = []  # the policy's windows, for the style judge and the SMP reward
    torch.set_num_threads(cfg.torch_threads)
    n = int(num_envs or min(cfg.num_envs, episodes))
    env = build_env(cfg, num_envs=n, seed=seed)
    try:
        if (int(header["obs_size"]), int(header["act_size"])) != (env.obs_size, env.num_actions):
            raise MismatchError(f"{path}: the policy takes {header['obs_size']} observations and gives "
                                f"{header['act_size']} actions, but its config's env ({cfg.task}) has "
                                f"{env.obs_size} and {env.num_actions}: the checkpoint's config was changed")
        judge = _style_judge(cfg, path, style_classifier, style, env) if style_classifier is not None else None
        smp, smp_skipped = _run_reward(cfg, header, env)
        if cfg.state_init == "reference":
            env.state_init = reference_init(cfg, env)
        elif cfg.state_init == "gsi":  # start where training started: states sampled from the run's prior
            try:
                env.state_init = gsi_init(cfg, env, seed)
            except (DataError, OSError) as exc:
                raise DataError(path, "the run starts its episodes in states sampled from its prior "
                                f"(state_init = \"gsi\"), and the prior cannot be loaded: {exc}") from None
    except BaseException:
        env.close()
        raise
    per_env = math.ceil(episodes / n)
    limit = max_steps or (per_env + 1) * env.max_steps
    ref = _reference_clip(cfg, env.spec) if cfg.task == "imitation" else None
    k_dtw = min(dtw_envs, n) if ref is not None else 0
    traj_pos = [[] for _ in range(k_dtw)]
    traj_rot = [[] for _ in range(k_dtw)]
    dtw_done = np.zeros(k_dtw, dtype=bool)

    task_sum, length = np.zeros(n), np.zeros(n, dtype=np.int64)
    ever = np.zeros(n, dtype=bool)
    count = np.zeros(n, dtype=np.int64)
    ep_return, ep_step_mean, ep_len, ep_success, ep_ever, ep_fall = [], [], [], [], [], []
    obs, _ = env.reset(seed=seed)
    speeds = SpeedTracking(env.task.speed_range) if env.task.speed_goal(env.frame) is not None else None
    try:
        for step in range(limit):
            if (count >= per_env).all():
                break
            with torch.no_grad():
                a = net.mean_action(torch.as_tensor(obs)).clamp(-1, 1).numpy()
            obs, r, term, trunc, info = env.step(a)
            task_sum += r
            length += 1
            if (judge is not None or smp is not None) and step % STYLE_STRIDE == 0:
                # windows within one episode, none holding a state replaced after a blow-up
                full = (length >= env.history.window) & (count < per_env) & ~info["nonfinite"]
                styled.append(info["windows"][full])
            ever |= info["success"]
            done = term | trunc
            if speeds is not None:  # of the step's own frame, taken before the env reset finished episodes
                speeds.add(info["speed_goal"], info["speed_reached"], r, (count < per_env) & ~info["nonfinite"])
            for e in range(k_dtw):  # the first episode of the first envs (the last frame is lost to the reset)
                if not dtw_done[e] and not done[e]:
                    traj_pos[e].append(env.frame.body_pos[e].copy())
                    traj_rot[e].append(env.frame.body_rot[e].copy())
            for i in np.flatnonzero(done):
                if count[i] < per_env:
                    ep_return.append(task_sum[i] / env.max_steps)
                    ep_step_mean.append(task_sum[i] / max(length[i], 1))
                    ep_len.append(int(length[i]))
                    ep_success.append(bool(info["success"][i]))
                    ep_ever.append(bool(ever[i]))
                    ep_fall.append(bool(info["fall"][i]))
                count[i] += 1
                task_sum[i], length[i], ever[i] = 0.0, 0, False
                if i < k_dtw:
                    dtw_done[i] = True
    finally:
        env.close()
    out = {"checkpoint": str(path), "iteration": header["iteration"], "samples": header["samples"],
           "task": cfg.task, "reward": cfg.reward, "episodes": len(ep_len),
           "normalized_task_return": float(np.mean(ep_return)) if ep_return else None,
           "normalized_task_return_std": float(np.std(ep_return)) if ep_return else None,
           "task_reward_per_step": float(np.mean(ep_step_mean)) if ep_step_mean else None,
           "episode_length": float(np.mean(ep_len)) if ep_len else None,
           "fall_rate": float(np.mean(ep_fall)) if ep_fall else None,
           # episodes that fell within their first second: start states the policy cannot carry on from
           "fall_within_1s_rate": float(np.mean(np.array(ep_fall) & (np.array(ep_len) <= round(1.0 / env.dt))))
           if ep_fall else None}
    if speeds is not None:
        out |= speeds.report()
    if cfg.task in ("getup", "carry"):
        out["success_rate"] = float(np.mean(ep_success)) if ep_success else None
        out["success_ever_rate"] = float(np.mean(ep_ever)) if ep_ever else None
    if ref is not None:
        errs = []
        for e in range(k_dtw):
            if len(traj_pos[e]) >= 2:
                errs.append(tracking_error(np.stack(traj_pos[e]), np.stack(traj_rot[e]), *ref))
        out["dtw_position_error"] = float(np.mean(errs)) if errs else None
        out["dtw_position_error_per_env"] = errs
        lengths = [len(t) for t in traj_pos if len(t) >= 2]
        out["dtw_standing_still"] = _standing_still_error(cfg, ref, lengths, seed) if lengths else None
    shape = (env.history.window, env.history.num_features)
    windows = np.concatenate(styled) if styled else np.zeros((0, *shape), np.float32)
    if smp is not None:
        from core.eval.reward_by_speed import reward_by_speed

        # The ablation's reward uses one timestep and means of its own: only its losses read here.
        out |= reward_by_speed(smp.inner, windows, env.feature_layout, with_reward=not cfg.random_single_timestep)
    elif smp_skipped:
        out["prior_by_speed"] = smp_skipped
    if judge is not None:
        clf, want = judge
        if len(windows):
            out |= clf.style_report(windows, want)
        else:  # every episode ended within a window's length: nothing to judge, the rest still counts
            out |= {"style": want, "style_accuracy": None, "style_distribution": None, "style_windows": 0}
        out["style_classifier"] = str(style_classifier)
    if write:
        run.write_eval(out)
    return out

