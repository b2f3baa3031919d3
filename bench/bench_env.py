"""Benchmark: env control steps/s (obs + task reward + prior windows) vs raw batched stepping.

Raw = ``BatchStepper`` alone on the same scene model and substeps (no observations, no
task, no resets), measured in the same run. Run: ``python bench/bench_env.py [--quick]``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from core.sim.stepper import BatchStepper
from core.sim.vec_env import VecEnv


def _rate(fn, n_envs: int, seconds: float) -> float:
    fn()  # warm up
    steps, t0 = 0, time.perf_counter()
    while True:
        fn()
        steps += 1
        dt = time.perf_counter() - t0
        if dt >= seconds and steps >= 3:
            return steps * n_envs / dt


def measure(n_envs: int, threads: int, task: str, substeps: int, seconds: float) -> tuple[float, float, float]:
    timestep = 1.0 / (30 * substeps)
    rng = np.random.default_rng(0)
    env = VecEnv(n_envs, task, num_threads=threads, substeps=substeps, timestep=timestep)
    env.reset()
    acts = rng.uniform(-0.3, 0.3, (n_envs, env.num_actions))
    env_rate = _rate(lambda: env.step(acts), n_envs, seconds)
    env.compute_windows = False
    env_nowin = _rate(lambda: env.step(acts), n_envs, seconds)
    raw = BatchStepper(env.model, threads)
    states = env.states
    ctrl = env.targets(acts)

    def raw_step():
        nonlocal states
        states, _ = raw.step(states, ctrl, substeps)
        if not np.isfinite(states).all():
            states = env.states

    raw_rate = _rate(raw_step, n_envs, seconds)
    raw.close()
    env.close()
    return raw_rate, env_rate, env_nowin


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--task", default="target_location")
    p.add_argument("--substeps", type=int, default=4)
    p.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    p.add_argument("--quick", action="store_true", help="only 256 envs on 2 threads")
    p.add_argument("--record", action="store_true", help="write the table into docs/benchmarks.md")
    a = p.parse_args()
    sizes = [256] if a.quick else [16, 64, 256, 1024]
    threads = [2] if a.quick else [1, 2]
    print(f"task={a.task} substeps={a.substeps} dt=1/{30 * a.substeps}  (control steps/s, 30 Hz)")
    print(f"{'envs':>5} {'thr':>3} {'raw':>9} {'env':>9} {'env/raw':>7} {'no-win':>9} {'nw/raw':>6}")
    rows = []
    for n in sizes:
        for t in threads:
            raw, env, nowin = measure(n, t, a.task, a.substeps, a.seconds)
            print(f"{n:5d} {t:3d} {raw:9.0f} {env:9.0f} {env / raw:7.2f} {nowin:9.0f} {nowin / raw:6.2f}", flush=True)
            rows.append([n, t, f"{raw:,.0f}", f"{env:,.0f}", f"{env / raw:.2f}", f"{nowin:,.0f}", f"{nowin / raw:.2f}"])
    if a.record:
        from bench.report import record, table

        body = table(rows, ["envs", "threads", "raw batched stepping", "env (obs + task + prior windows)",
                            "env / raw", "env without windows", "ratio"])
        body += (f"\n\nControl steps/s at 30 Hz, task {a.task}, {a.substeps} substeps (dt 1/{30 * a.substeps}); "
                 "raw = mujoco.rollout stepping of the same scene alone, measured in the same run. Goal: env/raw >= 0.8 "
                 "at 256 envs on 2 threads.")
        record("env", "Vectorized env: control steps/s against raw batched stepping", body,
               "python -m bench.bench_env --record" + (" --quick" if a.quick else ""))


if __name__ == "__main__":
    main()
