"""End-to-end training throughput: PPO (+ SMP reward) samples/s against env-only stepping.

    python -m bench.bench_train [--envs 64] [--iters 3] [--threads 2] [--prior PATH] [--quick] [--record]
    python -m bench.bench_train --policy CHECKPOINT [--envs 256] [--record]   # a long run's steady state

Measured in one process, one after the other: (1) the env stepped with random actions, (2)
training with reward "none" (rollout + PPO update), (3) training with the SMP reward for
priors of the paper's size (width 256, 2 layers) and the CPU size (width 128, 1 layer), fp32
and bf16, with the reward overlapped with the simulation (the default: each slice of the
rollout is scored on a worker thread while MuJoCo steps on) and, for the CPU size in bf16, also
scored once after the rollout (overlap_reward = false), beside the fused Adam the trainer uses, with
torch's per-tensor Adam, and starting episodes from GSI states, each refresh sampled in the loop
or ahead on a helper thread (gsi_prefetch), with the slices of the reward left after the rollout
scored by the reward thread alone (as before they were shared with the trainer's thread), with
the PPO update on the sim's threads, and with
its matmuls in bf16 where the numbers allow (ppo.update_bf16). Random-weight priors cost exactly what
trained ones do; ``--prior`` adds a real one.
The first iteration of each run is a warm-up and is not counted. Goal: SMP training >= 0.5x
env-only samples/s.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def env_only(num_envs: int, steps: int, threads: int) -> tuple[float, float]:
    """(samples/s, CPU seconds of the whole process per 32-step iteration)."""
    from core.sim.vec_env import VecEnv

    env = VecEnv(num_envs, task="target_speed", seed=0, num_threads=threads)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(64):  # a warm-up: the thread pool and the first contacts (a short one read 20% low)
        env.step(rng.uniform(-0.3, 0.3, (num_envs, env.num_actions)))
    t, c = time.perf_counter(), time.process_time()
    for _ in range(steps):
        env.step(rng.uniform(-0.3, 0.3, (num_envs, env.num_actions)))
    dt, cpu = time.perf_counter() - t, time.process_time() - c
    env.close()
    return num_envs * steps / dt, cpu / (steps / 32)


def policy_env_only(checkpoint: str, num_envs: int, steps: int) -> tuple[float, float]:
    """Env-only stepping in a trained policy's regime: its run's task and start states (GSI from its
    prior), stepped with its mean actions; the policy's forward is the only work beside MuJoCo.
    (samples/s, CPU seconds per 32-step iteration), as ``env_only``."""
    from core.rl.checkpoint import load_policy
    from core.rl.config import TrainerConfig
    from core.rl.evaluate import gsi_init
    from core.rl.trainer import build_env

    net, header = load_policy(checkpoint)
    cfg = TrainerConfig.from_dict(header["config"], checkpoint)
    env = build_env(cfg, num_envs=num_envs, seed=0)
    if cfg.state_init == "gsi":
        env.state_init = gsi_init(cfg, env, 0, size=1024)
    obs, _ = env.reset(seed=0)

    def step(o):
        with torch.no_grad():
            return env.step(net.mean_action(torch.as_tensor(o)).clamp(-1, 1).numpy())[0]

    for _ in range(64):
        obs = step(obs)
    t, c = time.perf_counter(), time.process_time()
    for _ in range(steps):
        obs = step(obs)
    dt, cpu = time.perf_counter() - t, time.process_time() - c
    env.close()
    return num_envs * steps / dt, cpu / (steps / 32)


def policy_config(checkpoint: str) -> dict:
    """The settings of the run a checkpoint comes from, to train on from it (``init_from``)."""
    from core.rl.checkpoint import load_policy

    header = load_policy(checkpoint)[1]
    saved = dict(header["config"])
    for k in ("out", "name", "description", "iterations", "checkpoint_every", "num_envs", "threads",
              "torch_threads", "init_from"):
        saved.pop(k, None)
    return dict(saved, init_from=str(Path(checkpoint).resolve()), start=int(header["iteration"]))


def random_prior(folder: Path, width: int, layers: int) -> str:
    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import save_prior
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.schedule import NoiseSchedule
    from core.motion.features import FeatureNormalizer, feature_layout

    torch.manual_seed(0)
    net = Denoiser(DenoiserConfig(width=width, layers=layers)).eval()
    norm = FeatureNormalizer(mean=np.zeros(114), std=np.ones(114))
    return str(save_prior(folder / f"prior_w{width}_l{layers}.safetensors", model=net, ema=net, normalizer=norm,
                          layout=feature_layout(humanoid()), schedule=NoiseSchedule(50), styles=[],
                          data_summary={}, step=0))


@contextlib.contextmanager
def unfused_adam():
    """The PPO optimizers as they were before Adam was fused (torch's per-tensor Adam): the
    baseline the fused kernel is measured against, in the same run."""
    import core.rl.ppo as ppo

    fused = ppo.make_optimizer

    def make(params, lr, cfg):
        opt = fused(params, lr, cfg)
        for g in opt.param_groups:
            g["fused"] = None
        return opt

    ppo.make_optimizer = make
    try:
        yield
    finally:
        ppo.make_optimizer = fused


@contextlib.contextmanager
def reward_wait_on_one_thread():
    """The trainer as it was before the leftover reward slices were shared (``_gather_losses``): after
    the rollout it waited for the reward thread to score them all, one core idle meanwhile."""
    from core.rl.trainer import Trainer

    shared = Trainer._gather_losses
    Trainer._gather_losses = lambda self, pending: np.concatenate([f.result() for f, _, _ in pending], axis=0)
    try:
        yield
    finally:
        Trainer._gather_losses = shared


def train_sps(out: Path, iters: int, fused_adam: bool = True, ppo_extra: dict | None = None,
              shared_wait: bool = True, start: int = 0, **kw) -> dict:
    """``iters`` timed iterations after a warm-up one; ``start``: the iteration an ``init_from``
    checkpoint is at (a branch counts its parent's iterations)."""
    from core.jobs.run_record import wall_seconds
    from core.rl.config import TrainerConfig
    from core.rl.trainer import train

    shutil.rmtree(out, ignore_errors=True)
    rows: list[dict] = []
    cpu: list[float] = []  # the process's CPU seconds (all its threads) at the end of each iteration
    kw["ppo"] = {**kw.get("ppo", {}), **(ppo_extra or {})}
    cfg = TrainerConfig(**{"task": "target_speed", **kw, "out": str(out), "iterations": start + iters + 1,
                           "checkpoint_every": 10_000})
    with contextlib.nullcontext() if fused_adam else unfused_adam(), \
            contextlib.nullcontext() if shared_wait else reward_wait_on_one_thread():
        train(cfg, callback=lambda r: rows.append(r) or cpu.append(time.process_time()) or True)
    rows = rows[1:]
    samples = sum(cfg.samples_per_iteration for _ in rows)
    total = sum(wall_seconds(r) for r in rows)
    return {"sps": samples / total, "cpu": (cpu[-1] - cpu[0]) / len(rows),
            "rollout": np.mean([r["time_rollout"] for r in rows]),
            "reward": np.mean([r["time_reward"] for r in rows]), "update": np.mean([r["time_update"] for r in rows]),
            "gsi": np.mean([r["time_gsi"] for r in rows])}


def columns(ratio: str, cores: int) -> list[str]:
    """The tables' header: per case its rate, the ratio to its baseline and where an iteration's time went."""
    return ["case", "samples/s", ratio, "rollout s/it", "reward s/it", "update s/it", "GSI s/it", "CPU s/it",
            f"best ratio on {cores} cores"]


def case_row(name: str, r: dict, baseline: float, bound: float) -> list[str]:
    """One training case's table row (``train_sps``'s result), its ratio to ``baseline`` samples/s."""
    return [name, f"{r['sps']:,.0f}", f"{r['sps'] / baseline:.2f}", f"{r['rollout']:.2f}", f"{r['reward']:.2f}",
            f"{r['update']:.2f}", f"{r['gsi']:.2f}", f"{r['cpu']:.2f}", f"{bound:.2f}"]


def steady_state(a, tmp: Path, base: float, base_cpu: float, common: dict, cores: int) -> int:
    """``--policy``: training on from a trained checkpoint with its run's settings (the regime a long
    run spends its hours in: long episodes, GSI refreshes), timed over one GSI refresh period so the
    refresh is paid as often as in the run, beside env-only stepping with that policy's own actions."""
    pol, pol_cpu = policy_env_only(a.policy, a.envs, 64 * a.iters)
    print(f"env only, the policy's actions {pol:8.0f} samples/s  ({a.policy})")
    kw = policy_config(a.policy)
    iters = max(a.iters, int(kw.get("gsi_every", 50)) if kw.get("state_init") == "gsi" else a.iters)
    r = train_sps(tmp / "run", iters, **{**common, **kw})  # the policy's own settings win
    wall = 32 * a.envs / pol
    bound = wall / max(wall, r["cpu"] / cores)
    print(f"ppo+smp from the policy   {r['sps']:8.0f} samples/s  ratio {r['sps'] / pol:5.2f} to its env only "
          f"({r['sps'] / base:.2f} to random actions); rollout {r['rollout']:.2f} s, reward {r['reward']:.2f} s, "
          f"update {r['update']:.2f} s, GSI {r['gsi']:.2f} s; CPU {r['cpu']:.2f} s, at best {bound:.2f}x", flush=True)
    if a.record:
        from bench.report import record, table

        rows = [["env only (random actions)", f"{base:,.0f}", "", "", "", "", "", f"{base_cpu:.2f}", ""],
                ["env only, the policy's mean actions (the baseline)", f"{pol:,.0f}", "1.00", "", "", "", "",
                 f"{pol_cpu:.2f}", "1.00"],
                case_row("ppo+smp from the policy, its run's settings", r, pol, bound)]
        body = table(rows, columns("ratio to the baseline", cores))
        body += (f"\n\nTraining on from {a.policy} (init_from) with its run's settings (prior, GSI, PPO, "
                 f"update threads), {a.envs} envs x 32 steps, {iters} timed iterations after a warm-up: one GSI "
                 "refresh period, so the refresh sampled ahead costs what it costs a long run. The baseline "
                 "steps the same envs from the same kind of start states with the policy's mean actions "
                 "(episodes as long as the training's; the policy's forward is its only other work). "
                 "Goal: PPO+SMP >= 0.5x env only.")
        record("train_steady", "End-to-end training in a long run's steady state: from a trained policy", body,
               f"python -m bench.bench_train --record --policy {a.policy}"
               + (f" --hidden {a.hidden}" if a.hidden != "1024,512" else "")
               + (f" --iters {a.iters}" if a.iters != 3 else "")
               + (f" --envs {a.envs}" if a.envs != 64 else ""))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2, help="MuJoCo threads")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--prior", default="", help="a trained prior checkpoint to include")
    ap.add_argument("--quick", action="store_true", help="only the CPU-size prior")
    ap.add_argument("--hidden", default="1024,512", help="actor and critic hidden sizes (reference 1024,512)")
    ap.add_argument("--policy", default="", help="a trained checkpoint: measure instead the steady state it trains "
                    "in (its run's settings, long episodes) against env-only stepping with its own actions")
    ap.add_argument("--record", action="store_true", help="write the table into docs/benchmarks.md")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.torch_threads)
    tmp = Path(tempfile.mkdtemp(prefix="bench_train_"))
    hidden = [int(h) for h in a.hidden.split(",")]
    common = dict(num_envs=a.envs, rollout_steps=32, threads=a.threads, torch_threads=a.torch_threads,
                  ppo=dict(actor_hidden=hidden, critic_hidden=hidden))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    try:
        base, base_cpu = env_only(a.envs, 64 * a.iters, a.threads)
        print(f"env only                 {base:8.0f} samples/s  ({a.envs} envs, {a.threads} threads, "
              f"torch {a.torch_threads}, policy {hidden})")
        if a.policy:
            return steady_state(a, tmp, base, base_cpu, common, cores)
        cases = [("ppo, no prior", dict(reward="none"))]
        sizes = [(128, 1)] if a.quick else [(128, 1), (256, 2)]
        for w, l in sizes:
            p = random_prior(tmp, w, l)
            for bf in (False, True):
                cases.append((f"ppo+smp w{w} l{l} {'bf16' if bf else 'fp32'}", dict(reward="smp", prior=p, reward_bf16=bf)))
            if (w, l) == (128, 1):
                cases.append(("ppo+smp w128 l1 bf16, reward after rollout",
                              dict(reward="smp", prior=p, reward_bf16=True, overlap_reward=False)))
                cases.append(("ppo+smp w128 l1 bf16, leftover reward on the reward thread alone",
                              dict(reward="smp", prior=p, reward_bf16=True, shared_wait=False)))
                cases.append(("ppo+smp w128 l1 bf16, Adam not fused",
                              dict(reward="smp", prior=p, reward_bf16=True, fused_adam=False)))
                # GSI at the reference's rate per iteration (a quarter of 4096 every 50: ~20 states),
                # scaled to the timed iterations: 80 of 320 every 4
                gsi = dict(reward="smp", prior=p, reward_bf16=True, state_init="gsi", gsi_size=320, gsi_every=4)
                cases.append(("ppo+smp w128 l1 bf16, GSI sampled in the loop", dict(gsi, gsi_prefetch=False)))
                cases.append(("ppo+smp w128 l1 bf16, GSI sampled ahead", dict(gsi, gsi_prefetch=True)))
                # the update on the sim's threads, which wait meanwhile (update_threads)
                cases.append((f"ppo+smp w128 l1 bf16, update on {a.threads} threads",
                              dict(reward="smp", prior=p, reward_bf16=True, update_threads=a.threads)))
                cases.append((f"ppo+smp w128 l1 bf16, GSI sampled ahead, update on {a.threads} threads",
                              dict(gsi, gsi_prefetch=True, update_threads=a.threads)))
                # bf16 matmuls in the PPO update (ppo.update_bf16: the actor's backward, the critic's hidden layers)
                cases.append(("ppo+smp w128 l1 bf16, update in bf16",
                              dict(reward="smp", prior=p, reward_bf16=True, ppo_extra=dict(update_bf16=True))))
                cases.append((f"ppo+smp w128 l1 bf16, GSI sampled ahead, update on {a.threads} threads in bf16",
                              dict(gsi, gsi_prefetch=True, update_threads=a.threads,
                                   ppo_extra=dict(update_bf16=True))))
        if a.prior:
            cases.append(("ppo+smp --prior bf16", dict(reward="smp", prior=a.prior, reward_bf16=True)))
        rows = [["env only (random actions)", f"{base:,.0f}", "1.00", "", "", "", "", f"{base_cpu:.2f}", "1.00"]]
        env_wall = 32 * a.envs / base  # seconds per iteration of stepping alone
        for name, kw in cases:
            r = train_sps(tmp / "run", a.iters, **common, **kw)
            # With every core busy all the time, an iteration takes at least its CPU time / cores
            # (and at least the stepping's wall time): the most any overlap of this work could reach.
            bound = env_wall / max(env_wall, r["cpu"] / cores)
            print(f"{name:24s} {r['sps']:8.0f} samples/s  ratio {r['sps'] / base:5.2f}   per iteration: "
                  f"rollout {r['rollout']:.2f} s, reward {r['reward']:.2f} s, update {r['update']:.2f} s, "
                  f"GSI {r['gsi']:.2f} s; "
                  f"CPU {r['cpu']:.2f} s, so at best {bound:.2f}x on {cores} cores", flush=True)
            rows.append(case_row(name, r, base, bound))
        again, again_cpu = env_only(a.envs, 64 * a.iters, a.threads)
        print(f"env only, again          {again:8.0f} samples/s  (ratios above use the first; "
              f"the box is shared, so compare the two)")
        rows.append(["env only, again", f"{again:,.0f}", f"{again / base:.2f}", "", "", "", "", f"{again_cpu:.2f}", ""])
        if a.record:
            from bench.report import record, table

            body = table(rows, columns("ratio to env only", cores))
            body += (f"\n\n{a.envs} envs x 32 steps per iteration, MuJoCo on {a.threads} threads, torch "
                     f"{a.torch_threads}, policy {hidden}, {a.iters} timed iterations after a warm-up. The overlapped "
                     "reward's denoiser time is inside 'rollout'; 'reward' is what is left after the rollout; "
                     "'GSI' is the refreshes' share of an iteration in the loop (waiting for them, when sampled "
                     "ahead). "
                     "'CPU s/it' is the process's CPU time (all threads) per iteration; 'best ratio' is what the "
                     f"same work would reach with all {cores} cores busy the whole time (an iteration cannot take "
                     "less than CPU time / cores), so no overlap of it can pass that. "
                     "Goal: PPO+SMP >= 0.5x env only.")
            record("train", "End-to-end training: PPO+SMP samples/s against env-only stepping", body,
                   "python -m bench.bench_train --record" + (" --quick" if a.quick else "")
                   + (f" --hidden {a.hidden}" if a.hidden != "1024,512" else "")
                   + (f" --iters {a.iters}" if a.iters != 3 else "")
                   + (f" --envs {a.envs}" if a.envs != 64 else ""))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
