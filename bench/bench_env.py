"""Benchmark: env control steps/s (obs + task reward + prior windows) vs raw batched stepping.

Raw = the env's own ``BatchStepper`` (same thread pool, same MjData) stepping the same scene
and substeps with nothing around it (no observations, no task, no resets). Two things keep
the comparison about the work around the physics and nothing else:
  - each raw round starts from the env's current states. Left to itself, a raw batch under
    fixed actions falls and lies on the floor, whose contacts cost the solver about 16% more
    than the env's mostly standing, auto-reset batch (measured at 256 envs);
  - raw, env and env without windows are measured interleaved, in rounds of a few control
    steps, and each ratio is the median of the per-round ratios, so load from other processes
    on a shared machine falls on all three alike. (A separate pool for raw, as this benchmark
    first had, measured raw slower than the whole env at times.)
Run: ``python -m bench.bench_env [--quick]``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from core.sim.vec_env import VecEnv

ROUND_STEPS = 5  # control steps per measurement per round


def measure(n_envs: int, threads: int, task: str, substeps: int, seconds: float) -> dict[str, float]:
    """Control steps/s of raw stepping, the env and the env without windows (``seconds`` of stepping
    each), and the env/raw and no-windows/raw ratios as medians over rounds."""
    timestep = 1.0 / (30 * substeps)
    rng = np.random.default_rng(0)
    env = VecEnv(n_envs, task, num_threads=threads, substeps=substeps, timestep=timestep)
    env.reset()
    acts = rng.uniform(-0.3, 0.3, (n_envs, env.num_actions))
    raw = env.stepper
    states = env.states
    ctrl = env.targets(acts)

    def env_step():
        env.compute_windows = True
        env.step(acts)

    def env_nowin():
        env.compute_windows = False
        env.step(acts)

    def raw_step():
        nonlocal states
        states, _ = raw.step(states, ctrl, substeps)
        if not np.isfinite(states).all():
            states = env.states

    runs = {"raw": raw_step, "env": env_step, "nowin": env_nowin}
    times: dict[str, list[float]] = {k: [] for k in runs}
    for fn in runs.values():  # warm up
        fn()
    while min(sum(t) for t in times.values()) < seconds or len(times["raw"]) < 5:
        for k, fn in runs.items():
            if k == "raw":  # step the env's own current states: the same contacts, the same physics cost
                states = env.states
            t0 = time.perf_counter()
            for _ in range(ROUND_STEPS):
                fn()
            times[k].append(time.perf_counter() - t0)
    env.close()
    out = {k: len(t) * ROUND_STEPS * n_envs / sum(t) for k, t in times.items()}
    # A load burst from another process can fall on one measurement of a round and not the
    # others; the median over rounds of the per-round ratio is robust to that, a ratio of the
    # totals is not.
    raw_t = np.array(times["raw"])
    out["env/raw"] = float(np.median(raw_t / np.array(times["env"])))
    out["nowin/raw"] = float(np.median(raw_t / np.array(times["nowin"])))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--task", default="target_location")
    p.add_argument("--substeps", type=int, default=4)
    p.add_argument("--seconds", type=float, default=2.0,
                   help="seconds of stepping for each of raw, env and env without windows, per row")
    p.add_argument("--quick", action="store_true", help="only 256 envs on 2 threads")
    p.add_argument("--record", action="store_true", help="write the table into docs/benchmarks.md")
    p.add_argument("--note", default="", help="a sentence recorded under the table (e.g. what else loaded the machine)")
    a = p.parse_args()
    sizes = [256] if a.quick else [16, 64, 256, 1024]
    threads = [2] if a.quick else [1, 2]
    print(f"task={a.task} substeps={a.substeps} dt=1/{30 * a.substeps}  (control steps/s, 30 Hz)")
    print(f"{'envs':>5} {'thr':>3} {'raw':>9} {'env':>9} {'env/raw':>7} {'no-win':>9} {'nw/raw':>6}")
    rows = []
    for n in sizes:
        for t in threads:
            m = measure(n, t, a.task, a.substeps, a.seconds)
            raw, env, nowin, r_env, r_nowin = m["raw"], m["env"], m["nowin"], m["env/raw"], m["nowin/raw"]
            print(f"{n:5d} {t:3d} {raw:9.0f} {env:9.0f} {r_env:7.2f} {nowin:9.0f} {r_nowin:6.2f}", flush=True)
            rows.append([n, t, f"{raw:,.0f}", f"{env:,.0f}", f"{r_env:.2f}", f"{nowin:,.0f}", f"{r_nowin:.2f}"])
    if a.record:
        from bench.report import record, table

        body = table(rows, ["envs", "threads", "raw batched stepping", "env (obs + task + prior windows)",
                            "env / raw", "env without windows", "without windows / raw"])
        body += (f"\n\nControl steps/s at 30 Hz, task {a.task}, {a.substeps} substeps (dt 1/{30 * a.substeps}); "
                 "raw = mujoco.rollout stepping of the same scene alone, measured interleaved with the env "
                 f"(rounds of {ROUND_STEPS} steps each) in the same run, each raw round from the env's current "
                 "states; the ratios are medians over rounds of the per-round ratio, so load from other "
                 "processes falls on both alike. Goal: env/raw >= 0.8 at 256 envs on 2 threads.")
        if a.note:
            body += " " + a.note
        record("env", "Vectorized env: control steps/s against raw batched stepping", body,
               "python -m bench.bench_env --record" + (" --quick" if a.quick else ""))


if __name__ == "__main__":
    main()
