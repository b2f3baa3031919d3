"""A stand-in entry for checking the job machinery end to end: it sleeps and logs, it learns nothing.

``JobSpec(entry="core.jobs.smoke:train")`` runs this instead of the RL trainer. It writes the
run-folder files a real trainer writes (started event, one metrics row per iteration with
synthetic numbers, finished event) at ``extra["seconds_per_iteration"]`` per iteration, and
obeys the stop callback, so tests and a first-run demo of the queue exercise real processes,
signals, progress and logs without minutes of PPO. ``extra["fail_at"]`` raises at that iteration.
"""
from __future__ import annotations

import math
import time

from core.jobs.run_dir import RunDir


def train(cfg: dict, callback=None) -> None:
    rd = RunDir(cfg["out"])
    rd.create()
    rd.write_spec(cfg)
    rd.event("started", iterations=cfg["iterations"])
    dt = float(cfg.get("seconds_per_iteration", 0.05))
    fail_at = cfg.get("fail_at")
    t0 = time.time()
    for it in range(1, int(cfg["iterations"]) + 1):
        time.sleep(dt)
        if fail_at is not None and it >= int(fail_at):
            raise RuntimeError(f"smoke job asked to fail at iteration {it}")
        ret = 1.0 - math.exp(-it / 20.0)
        rd.append_metrics({"iteration": it, "time": time.time() - t0, "return_mean": ret,
                           "smp_reward_mean": 0.5 + 0.4 * ret, "task_reward_mean": ret})
        rd.log(f"iteration {it}: return {ret:.3f}")
        if callback is not None and not callback(it):
            rd.event("finished", iteration=it, stopped=True)
            return
    rd.event("finished", iteration=int(cfg["iterations"]))
