"""Write docs/results.md from run folders: our numbers beside the paper's, never typed by hand.

For each experiment below it reads ``runs/train/<name>/`` (spec.json, metrics.jsonl,
eval.json from ``python main.py eval RUN``) and reports the evaluated metric, samples,
iterations, CPU hours (wall time of the training iterations x the CPU threads used) and
the seed. A second table sets SMP beside AMP, AMP-frozen and no prior on target speed and
walk imitation. Runs that do not exist yet are listed as such; no number is ever typed in.
Run: python scripts/make_results.py [--runs runs/train]
"""
from __future__ import annotations

import argparse
import json
import sys
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from core.files import atomic_write_text  # noqa: E402
from core.jobs.run_dir import RunDir  # noqa: E402

# (run name, what it is, metric key in eval.json, paper value, goal for this project)
EXPERIMENTS = [
    ("target_speed_cpu", "Target speed, walk-jog-run prior (SMP)", "normalized_task_return", 0.918, ">= 0.85"),
    ("target_speed_no_prior", "Target speed, no prior", "normalized_task_return", 0.905, ""),
    ("imitation_walk_cpu", "Walk imitation, clip prior (SMP)", "dtw_position_error", 0.030, "<= 0.05 m"),
    ("imitation_run", "Run imitation (SMP)", "dtw_position_error", 0.067, ""),
    ("ablation_run_single_timestep", "Run imitation, single random timestep", "dtw_position_error", 0.062, ""),
    ("steering", "Steering, locomotion prior (SMP)", "normalized_task_return", 0.914, ""),
    ("location", "Target location, locomotion prior (SMP)", "normalized_task_return", 0.793, ""),
    ("dodgeball", "Dodgeball, locomotion prior (SMP)", "normalized_task_return", 0.733, ""),
    ("getup", "Getup (SMP)", "normalized_task_return", 0.897, ""),
    ("target_speed_amp_cpu", "Target speed, AMP", "normalized_task_return", 0.904, ""),
    ("target_speed_amp_frozen_cpu", "Target speed, AMP-frozen", "normalized_task_return", 0.158, ""),
    ("target_speed_no_prior_cpu", "Target speed, no prior (CPU sizes)", "normalized_task_return", 0.905, ""),
    ("imitation_walk_amp_cpu", "Walk imitation, AMP", "dtw_position_error", 0.028, ""),
    ("imitation_walk_amp_frozen_cpu", "Walk imitation, AMP-frozen", "dtw_position_error", 0.044, ""),
]

# SMP beside the baselines on the same task, sizes and PPO settings (paper Tables 2 and 4):
# (experiment, metric key, [(column, run name or None, paper value or None)]). Imitation has no
# task reward, so a no-prior policy has nothing to learn and the paper shows none.
BASELINES = [
    ("Target speed (normalized return)", "normalized_task_return",
     [("SMP", "target_speed_cpu", 0.918), ("AMP", "target_speed_amp_cpu", 0.904),
      ("AMP-frozen", "target_speed_amp_frozen_cpu", 0.158), ("no prior", "target_speed_no_prior_cpu", 0.905)]),
    ("Walk imitation (DTW position error)", "dtw_position_error",
     [("SMP", "imitation_walk_cpu", 0.030), ("AMP", "imitation_walk_amp_cpu", 0.028),
      ("AMP-frozen", "imitation_walk_amp_frozen_cpu", 0.044), ("no prior", None, None)]),
]


def summarize(run: RunDir) -> dict | None:
    if not run.path.is_dir():
        return None
    spec = run.read_spec() or {}
    metrics = run.metrics()
    ev_path = run.path / "eval.json"
    ev = json.loads(ev_path.read_text()) if ev_path.exists() else {}
    wall = sum((m.get("time_rollout") or 0) + (m.get("time_reward") or 0) + (m.get("time_update") or 0)
               for m in metrics)
    cfg = spec.get("config", spec)  # spec.json holds the resolved config under "config"
    threads = max(int(cfg.get("threads", 1) or 1), int(cfg.get("torch_threads", 1) or 1))
    return {"spec": cfg, "eval": ev, "iterations": metrics[-1]["iteration"] if metrics else 0,
            "samples": metrics[-1]["samples"] if metrics else 0, "cpu_hours": wall * threads / 3600.0,
            "status": run.status()}


def fmt(v, key: str) -> str:
    if v is None:
        return "—"
    return f"{v:.3f} m" if "dtw" in key else f"{v:.3f}"


def baseline_cell(runs: Path, name: str | None, key: str, paper: float | None) -> str:
    """"ours / paper" for one method; says "not run" or "not evaluated" rather than inventing a number."""
    if name is None:
        return "n/a"
    s = summarize(RunDir(runs / name))
    if s is None:
        ours = "not run"
    elif not s["eval"]:
        ours = f"not evaluated ({s['iterations']} it)"
    else:
        ours = f"{fmt(s['eval'].get(key), key)} ({s['iterations']} it)"
    return f"{ours} / {fmt(paper, key)}"


def baselines_table(runs: Path) -> str:
    cols = [c for c, _, _ in BASELINES[0][2]]
    lines = ["| experiment | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for what, key, methods in BASELINES:
        cells = [baseline_cell(runs, name, key, paper) for _, name, paper in methods]
        lines.append(f"| {what} | " + " | ".join(cells) + " |")
    runs_used = ", ".join(f"`{n}`" for _, _, ms in BASELINES for _, n, _ in ms if n)
    return "\n".join(lines) + f"\n\nEach cell: ours (PPO iterations) / paper. Runs: {runs_used}.\n"


def build_text(runs: Path) -> str:
    rows = []
    for name, what, key, paper, goal in EXPERIMENTS:
        s = summarize(RunDir(runs / name))
        if s is None:
            rows.append(f"| {what} | `{name}` | not run yet | {fmt(paper, key)} | {goal} | | | | |")
            continue
        ours = s["eval"].get(key)
        note = "" if s["eval"] else " (not evaluated yet)"
        rows.append(f"| {what} | `{name}` | {fmt(ours, key)}{note} | {fmt(paper, key)} | {goal} | "
                    f"{s['iterations']} | {s['samples']:,} | {s['cpu_hours']:.2f} | {s['spec'].get('seed', '')} |")
    return (f"# Results\n\nGenerated by `python scripts/make_results.py` on {date.today().isoformat()} from the run "
            "folders under `runs/train/` (the long runs are started by `scripts/long_runs.sh` and evaluated with "
            "`python main.py eval RUN`). Paper values are from the SMP paper (GPU, 4096 envs, hours of training); "
            "ours are CPU runs on 2 cores, so sample counts are orders of magnitude smaller.\n\n"
            "| experiment | run | ours | paper | goal | iterations | samples | CPU hours | seed |\n"
            "|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
            "## SMP beside AMP, AMP-frozen and no prior\n\n"
            "AMP trains its discriminator on the clips during policy training; AMP-frozen reuses the AMP run's "
            "discriminator without updates; no prior uses the task reward alone. All use the SMP run's task, "
            "network sizes and PPO settings.\n\n" + baselines_table(runs))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", default=str(ROOT / "runs/train"))
    ap.add_argument("--out", default=str(ROOT / "docs/results.md"))
    a = ap.parse_args(argv)
    text = build_text(Path(a.runs))
    atomic_write_text(a.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
