"""Write docs/results.md from run folders: our numbers beside the paper's, never typed by hand.

It first refreshes the record of every run folder under ``runs/train/`` in ``docs/runs/<name>.json``
(core/jobs/run_record.py: the config, each evaluation with its training cost, start and end
means, a learning curve), then writes the page from those records, so a run whose folder is gone
(run folders stay out of git) is still reported from the record committed when it was last seen.
For each experiment below it reports the evaluated metric with the
iterations, samples and CPU hours (wall time of the training iterations x the CPU threads used)
up to the evaluated checkpoint, and the seed. A second table sets SMP beside AMP, AMP-frozen and
no prior on target speed and walk imitation. Experiments trained again under other seeds (folders
NAME_seedS) get their seeds side by side. A further section follows every run (also ones outside the
experiment list, e.g. archived variants): episode length and per-step rewards at the start and
the end of training, learning curves drawn into docs/learning_curves.png, and the policy's
contact sheet and video when scripts/make_policy_media.py made them. Runs that do not exist yet
are listed as such; no number is ever typed in.
Run: python scripts/make_results.py [--runs runs/train] [--records docs/runs]
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from collections import Counter
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from core.files import atomic_write_text  # noqa: E402
from core.errors import SMPError  # noqa: E402
from core.jobs.run_record import CURVE_KEYS, WINDOW, collect_records  # noqa: E402

# (run name, what it is, metric key in eval.json, paper value, goal for this project)
EXPERIMENTS = [
    ("target_speed_cpu", "Target speed, walk-jog-run prior (SMP)", "normalized_task_return", 0.918, ">= 0.85"),
    ("target_speed_kl_cpu", "Target speed, SMP, adaptive-KL actor rate", "normalized_task_return", 0.918, ""),
    ("target_speed_task08_cpu", "Target speed, SMP, task weight 0.8 and prior weight 0.2", "normalized_task_return", 0.918, ""),
    ("target_speed_task08_lr3e5_cpu", "Target speed, SMP, task 0.8 / prior 0.2, actor rate 3e-5 (1e-4 clipped half the ratios)",
     "normalized_task_return", 0.918, ""),
    ("target_speed_task08_lr3e5_anneal_cpu", "Target speed, SMP, task 0.8 / prior 0.2: the 3e-5 run branched at 21000 "
     "iterations, on at actor rate 1e-5", "normalized_task_return", 0.918, ""),
    ("target_speed_task08_lr3e5_envs256_cpu", "Target speed, SMP, task 0.8 / prior 0.2: the 3e-5 run branched at 21000 "
     "iterations, on at 256 envs (8192 samples per update)", "normalized_task_return", 0.918, ""),
    ("target_speed_task08_envs256_cpu", "Target speed, SMP, task 0.8 / prior 0.2, 256 envs from the start (8192 samples "
     "per update), actor rate 3e-5, bf16 update", "normalized_task_return", 0.918, ""),
    ("target_speed_task08_envs256_lr6e5_cpu", "Target speed, SMP, task 0.8 / prior 0.2, 256 envs: that run branched at 200 "
     "iterations, on at actor rate 6e-5", "normalized_task_return", 0.918, ""),
    ("target_speed_task08_envs512_cpu", "Target speed, SMP, task 0.8 / prior 0.2: the 6e-5 run branched at 4140 "
     "iterations, on at 512 envs (16384 samples per update)", "normalized_task_return", 0.918, ""),
    ("target_speed_task08_lr1e5_cpu", "Target speed, SMP, task 0.8 / prior 0.2, actor rate 1e-5",
     "normalized_task_return", 0.918, ""),
    ("target_speed_task08_std005_cpu", "Target speed, SMP, task 0.8 / prior 0.2, the reference action std 0.05",
     "normalized_task_return", 0.918, ""),
    ("target_speed_no_prior", "Target speed, no prior", "normalized_task_return", 0.905, ""),
    ("imitation_walk_cpu", "Walk imitation, clip prior (SMP)", "dtw_position_error", 0.030, "<= 0.05 m"),
    ("imitation_run_cpu", "Run imitation, clip prior (SMP)", "dtw_position_error", 0.067, ""),
    ("imitation_crawl_cpu", "Crawl imitation, clip prior (SMP)", "dtw_position_error", 0.011, ""),
    ("imitation_run_single_cpu", "Run imitation, single random timestep (ablation g)", "dtw_position_error", 0.062, ""),
    ("imitation_spinkick_cpu", "Spinkick imitation, clip prior (SMP)", "dtw_position_error", 0.059, ""),
    ("imitation_spinkick_lr3e5_cpu", "Spinkick imitation, clip prior (SMP), actor rate 3e-5 (1e-4 clipped most ratios)",
     "dtw_position_error", 0.059, ""),
    ("imitation_cartwheel_cpu", "Cartwheel imitation, clip prior (SMP)", "dtw_position_error", 0.043, ""),
    ("imitation_cartwheel_single_cpu", "Cartwheel imitation, single random timestep (ablation g)",
     "dtw_position_error", 0.058, ""),
    ("imitation_backflip_cpu", "Backflip imitation, clip prior (SMP)", "dtw_position_error", 0.069, ""),
    ("imitation_backflip_single_cpu", "Backflip imitation, single random timestep (ablation g)",
     "dtw_position_error", 0.195, ""),
    ("imitation_backflip_world_cpu", "Backflip imitation, clip prior, world-frame features and observations "
     "(the reference's global_obs)", "dtw_position_error", 0.069, ""),
    ("imitation_run", "Run imitation (SMP)", "dtw_position_error", 0.067, ""),
    ("ablation_run_single_timestep", "Run imitation, single random timestep", "dtw_position_error", 0.062, ""),
    ("steering_cpu", "Steering, locomotion prior without long_walk3, at 29k steps (SMP, CPU sizes)", "normalized_task_return", 0.914, ""),
    ("style_old_walk_cpu", "Walk in the 'old' style, CFG on the Bandai style prior (e; paper: 12 100STYLE "
     "styles on target location)", "style_accuracy", 0.962, ""),
    ("steering", "Steering, locomotion prior (SMP)", "normalized_task_return", 0.914, ""),
    ("location_cpu", "Target location, locomotion prior without long_walk3, at 29k steps (SMP, CPU sizes)",
     "normalized_task_return", 0.793, ""),
    ("location_task08_cpu", "Target location, SMP, task weight 0.8 and prior weight 0.2", "normalized_task_return", 0.793, ""),
    ("location", "Target location, locomotion prior (SMP)", "normalized_task_return", 0.793, ""),
    ("dodgeball_cpu", "Dodgeball, locomotion prior without long_walk3, at 29k steps (SMP, CPU sizes)",
     "normalized_task_return", 0.733, ""),
    ("dodgeball", "Dodgeball, locomotion prior (SMP)", "normalized_task_return", 0.733, ""),
    ("getup_cpu", "Getup, locomotion prior without long_walk3, at 29k steps (SMP, CPU sizes)",
     "normalized_task_return", 0.897, ""),
    ("getup_cpu", "Getup: episodes ending up (success rate)", "success_rate", 0.998, ""),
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


def summarize(recs: dict, name: str) -> dict | None:
    """A run's latest evaluation with the training it cost, from its record; None if there is none."""
    rec = recs.get(name)
    if rec is None:
        return None
    ev = rec["evals"][-1] if rec["evals"] else {}
    trained = ev.get("trained") or {"iterations": rec["iterations"], "samples": rec["samples"],
                                     "cpu_hours": rec.get("cpu_hours")}
    return {"spec": rec["config"], "eval": ev, "iterations": trained["iterations"], "samples": trained["samples"],
            "cpu_hours": trained.get("cpu_hours"), "status": rec.get("status"), "source": rec["source"]}


def fmt(v, key: str) -> str:
    if v is None:
        return "—"
    return f"{v:.3f} m" if "dtw" in key else f"{v:.3f}"


def baseline_cell(recs: dict, name: str | None, key: str, paper: float | None) -> str:
    """"ours / paper" for one method; says "not run" or "not evaluated" rather than inventing a number."""
    if name is None:
        return "n/a"
    s = summarize(recs, name)
    if s is None:
        ours = "not run"
    elif not s["eval"]:
        ours = f"not evaluated ({s['iterations']} it)"
    else:
        ours = f"{fmt(s['eval'].get(key), key)} ({s['iterations']} it)"
    return f"{ours} / {fmt(paper, key)}"


def baselines_table(recs: dict) -> str:
    cols = [c for c, _, _ in BASELINES[0][2]]
    lines = ["| experiment | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for what, key, methods in BASELINES:
        cells = [baseline_cell(recs, name, key, paper) for _, name, paper in methods]
        lines.append(f"| {what} | " + " | ".join(cells) + " |")
    runs_used = ", ".join(f"`{n}`" for _, _, ms in BASELINES for _, n, _ in ms if n)
    return "\n".join(lines) + f"\n\nEach cell: ours (PPO iterations) / paper. Runs: {runs_used}.\n"


# The exploration-noise check behind the CPU experiments' action std (resources/experiments/*_cpu.toml):
# the same stand-still run under the reference std and under the CPU one.
NOISE_CHECK = ["stand_still_std005_cpu", "stand_still_cpu"]


def noise_check_section(recs: dict) -> str:
    """Stand-still runs side by side: action std, training episode length, evaluated return and falls."""
    lines = ["## Exploration noise: a balance check", "",
             "Stand still (target speed 0 m/s, no prior, from the rest pose), the same PPO settings "
             "under two fixed action stds. Held without noise the rest pose stands; under exploration "
             "noise it falls within seconds, so the policy has to learn to balance. "
             "The CPU experiments use the std under which it does.", "",
             "| run | action std | iterations | episode length while training (first -> last) | "
             "normalized return (eval) | episode length (eval) | falls (eval) | actor lr |", "|---|---|---|---|---|---|---|---|"]
    for name in NOISE_CHECK:
        s = summarize(recs, name)
        if s is None:
            lines.append(f"| `{name}` | | not run yet | | | | | |")
            continue
        a, b = recs[name]["first"].get("episode_length"), recs[name]["last"].get("episode_length")
        ev = s["eval"]
        ppo = s["spec"].get("ppo") or {}
        length, falls = ev.get("episode_length"), ev.get("fall_rate")
        evald = (f"{fmt(ev.get('normalized_task_return'), 'normalized_task_return')} | {'—' if length is None else f'{length:.0f}'} | "
                 f"{'—' if falls is None else f'{falls:.0%}'}") if ev else "not evaluated | | "
        pair = "—" if a is None or b is None else f"{a:.3g} -> {b:.3g}"
        lines.append(f"| `{name}` | {ppo.get('action_std', '')} | {s['iterations']} | {pair} | {evald} | "
                     f"{ppo.get('actor_lr', '')} |")
    return "\n".join(lines) + "\n"


# Runs of one experiment that differ in the actor's learning rate (and, for the base, in seed): each
# group's base first. With a fixed action std of 0.02, Adam's steps at 1e-4 moved the policy far past
# PPO's clip range in every CPU experiment; these runs measure what smaller steps do.
LR_SWEEPS = [
    ["target_speed_task08_cpu", "target_speed_task08_cpu_seed1", "target_speed_task08_cpu_seed2",
     "target_speed_task08_lr3e5_cpu", "target_speed_task08_lr3e5_cpu_seed1", "target_speed_task08_lr3e5_anneal_cpu",
     "target_speed_task08_lr1e5_cpu"],
    ["imitation_spinkick_cpu", "imitation_spinkick_lr3e5_cpu"],
]


def _curve_at(rec: dict, key: str, samples: int):
    """The record's curve value for ``key`` at the last point at or before ``samples``, or None."""
    curve = rec.get("curve") or {}
    xs, ys = curve.get("samples") or [], curve.get(key) or []
    best = None
    for x, y in zip(xs, ys):
        if x <= samples:
            best = y
    return best


def lr_sweep_section(recs: dict) -> str:
    """Each group of LR_SWEEPS at the iteration the most of its runs were evaluated at: the actor
    rate, how far an update moved the policy there (KL, clipped share), the training episode length
    and prior reward, and the evaluated metric. Empty when no group has two runs."""
    blocks = []
    for group in LR_SWEEPS:
        names = [n for n in group if n in recs]
        if len(names) < 2:
            continue
        key = _metric_key(names[0])
        by_iter = [{e["iteration"]: e for e in recs[n]["evals"] if e.get(key) is not None} for n in names]
        it = _most_evaluated(by_iter)
        lines = [f"`{names[0]}` and its variants at iteration {it if it is not None else '—'}:", "",
                 "| run | actor lr | seed | KL per update | ratios clipped | episode length | prior reward | "
                 f"{key} (eval) | falls (eval) |", "|---|---|---|---|---|---|---|---|---|"]
        for n, d in zip(names, by_iter):
            rec = recs[n]
            ppo = rec["config"].get("ppo") or {}
            samples = it * int(rec["samples"] / max(rec["iterations"], 1)) if it is not None else 0
            def cell(k, f):
                v = _curve_at(rec, k, samples) if it is not None and rec["iterations"] >= it else None
                return "—" if v is None else f.format(v)
            e = d.get(it)
            metric = (fmt(e[key], key) if e else
                      f"({rec['iterations']} it trained)" if it is not None and rec["iterations"] < it else "not evaluated")
            falls = e.get("fall_rate") if e else None
            lines.append(f"| `{n}` | {ppo.get('actor_lr', '')} | {rec['config'].get('seed', 0)} | {cell('kl', '{:.3f}')} | "
                         f"{cell('clip_frac', '{:.0%}')} | {cell('episode_length', '{:.1f}')} | "
                         f"{cell('reward_prior_mean', '{:.3f}')} | {metric} | {'—' if falls is None else f'{falls:.0%}'} |")
        blocks.append("\n".join(lines))
    if not blocks:
        return ""
    return "\n".join([
        "## PPO step size: the actor-rate sweep", "",
        "The same experiment under smaller actor learning rates (Adam; the CPU experiments' default is "
        "1e-4). KL per update is KL(rollout policy || updated policy) over the whole rollout, summed over "
        "the 28 action dimensions; ratios clipped is the share of samples whose probability ratio left "
        "PPO's [0.8, 1.2] during the update. Both, and the training episode length and prior reward per "
        "step, are read off the run record's curve (means over 20 iterations, at most 200 points a run) "
        "at its last point at or before the compared iteration, so for a long run up to 1/200 of its "
        "length earlier; a mean, one update that moved far can dominate it. Runs written before "
        "2026-12-13 kept no KL in their records: —.", "", *[b + "\n" for b in blocks]])


def reward_by_speed_section(recs: dict) -> str:
    """For every run whose latest evaluation has it: the share, SDS loss and SMP reward of the
    policy's windows by speed (core/eval/reward_by_speed.py). Empty when no run has it."""
    bins = ("still", "slow", "moving")
    rows = []
    for name in sorted(recs):
        ev = recs[name]["evals"][-1] if recs[name]["evals"] else {}
        if "prior_windows_still" not in ev:
            continue

        def cell(b: str) -> str:
            share, loss, r = (ev.get(f"prior_{k}_{b}") for k in ("windows", "sds_loss", "reward"))
            if not share:
                return "none"
            return (f"{share:.0%}" if share >= 0.005 else "<1%") + f": {loss:.3f}" + ("" if r is None else f", r {r:.3f}")

        rows.append(f"| `{name}` | {ev['iteration']} | " + " | ".join(cell(b) for b in bins) + " |")
    if not rows:
        return ""
    return "\n".join([
        "## What the SMP reward pays for, by speed", "",
        "The windows each SMP run's policy made in its latest evaluation (every third step), by the root's mean "
        "horizontal speed over the window: still (< 0.1 m/s), slow (0.1-0.8 m/s), moving (>= 0.8 m/s). Each "
        "cell: the share of the windows, their mean ensemble SDS loss under the run's prior and, after r, the "
        "mean SMP reward they earn under the run's running loss means (the single-timestep ablations report "
        "the loss only). Where the still windows score the lowest loss, standing is what the prior pays the "
        "policy best for; bench_prior's full-prior part sets these losses beside the real clips'. A run "
        "evaluated before evaluation reported this has no row: `python main.py eval RUN --checkpoint latest` "
        "adds one.", "",
        "| run | iteration | still | slow | moving |", "|---|---|---|---|---|", *rows]) + "\n"


def speed_tracking_section(recs: dict) -> str:
    """For every run whose latest evaluation has it: the speed the policy reached and the task reward
    it earned, by the goal speed asked for (core/eval/speed_tracking.py), one table per set of goal
    bins (target speed and steering ask over different ranges). Empty when no run has it."""
    tables: dict[tuple[str, ...], list[str]] = {}
    for name in sorted(recs):
        ev = recs[name]["evals"][-1] if recs[name]["evals"] else {}
        n = ev.get("speed_tracking_bins")
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            continue
        bins = [f"speed_tracking_{i}" for i in range(n)]
        edges = tuple(f"{ev[f'{b}_goal_low']:g}-{ev[f'{b}_goal_high']:g}" for b in bins)

        def cell(b: str) -> str:
            v, sd, r = (ev.get(f"{b}_{k}") for k in ("speed", "speed_std", "task_reward"))
            return "—" if None in (v, sd, r) else f"{v:.2f} ± {sd:.2f}, r {r:.2f}"

        falls = ev.get("fall_within_1s_rate")
        tables.setdefault(edges, []).append(
            f"| `{name}` | {ev['iteration']} | " + " | ".join(cell(b) for b in bins)
            + f" | {'' if falls is None else f'{falls:.0%}'} |")
    if not tables:
        return ""
    lines = [
        "## Speed reached, by the speed asked for", "",
        "Every step of the episodes each speed-goal run's latest evaluation counted, by its goal speed in m/s (equal bins over the "
        "task's range): the mean and spread of the speed the root moved at along the goal's direction and, "
        "after r, the mean task reward per step. A policy that keeps one pace whatever it is asked shows one "
        "speed across the row. The last column: the share of episodes that fell within their first second, "
        "from start states the policy could not carry on from. A run evaluated before evaluation reported "
        "this has no row: `python main.py eval RUN --checkpoint latest` adds one."]
    for edges, rows in tables.items():
        lines += ["", "| run | iteration | " + " | ".join(f"goal {e} m/s" for e in edges) + " | fell within 1 s |",
                  "|---|---|" + "---|" * len(edges) + "---|", *rows]
    return "\n".join(lines) + "\n"


SEEDED = re.compile(r"^(?P<base>.+)_seed(?P<seed>\d+)$")


def seed_groups(recs: dict) -> dict[str, list[str]]:
    """Each experiment trained again under other seeds (scripts/long_runs.sh `seeded`: folders named
    NAME_seedS), with its own run first: {NAME: [NAME, NAME_seed1, ...]}."""
    groups: dict[str, list[str]] = {}
    for name in sorted(recs):
        m = SEEDED.match(name)
        if m:
            groups.setdefault(m["base"], []).append(name)
    return {b: ([b] if b in recs else []) + sorted(v, key=lambda n: int(SEEDED.match(n)["seed"]))
            for b, v in groups.items()}


def _metric_key(name: str) -> str:
    return next((key for n, _, key, _, _ in EXPERIMENTS if n == name), "normalized_task_return")


def _most_evaluated(by_iter: list[dict]) -> int | None:
    """The iteration the most runs were evaluated at (the larger on a tie), given each run's
    {iteration: evaluation}: a run still training must not pull a comparison down to the one run
    evaluated furthest."""
    reached = Counter(i for d in by_iter for i in d)
    return max(reached, key=lambda i: (reached[i], i)) if reached else None


def seeds_section(recs: dict) -> str:
    """The seeds of each experiment side by side at the iteration the most of them were evaluated at:
    each seed's value and fall rate, their mean and range. Empty when no run has other seeds."""
    rows = []
    for base, names in seed_groups(recs).items():
        key = _metric_key(base)
        by_iter = [{e["iteration"]: e for e in recs[n]["evals"] if e.get(key) is not None} for n in names]
        it = _most_evaluated(by_iter)
        cells, values = [], []
        for n, d in zip(names, by_iter):
            seed = recs[n]["config"].get("seed", "?")
            e = d.get(it)
            if e is None:
                target, done = recs[n]["config"].get("iterations"), recs[n]["iterations"]
                why = (f"trains to {target} only" if isinstance(target, int) and target < it else
                       f"{done} it trained so far" if done < it else "that checkpoint not evaluated")
                cells.append(f"seed {seed}: not evaluated at {it} ({why})")
                continue
            values.append(e[key])
            falls, sd, eps = e.get("fall_rate"), e.get(f"{key}_std"), e.get("episodes")
            # the evaluation's std is the population one (ddof 0): sd / sqrt(n - 1) is sample std / sqrt(n)
            se = f" ± {fmt(sd / math.sqrt(eps - 1), key)}" if sd is not None and isinstance(eps, int) and eps > 1 else ""
            cells.append(f"seed {seed}: {fmt(e[key], key)}{se}" + ("" if falls is None else f", {falls:.0%} falls"))
        spread = (f"{fmt(sum(values) / len(values), key)} ({fmt(min(values), key)} to {fmt(max(values), key)})"
                  if len(values) > 1 else "—")
        rows.append(f"| `{base}` | {key} | {it if it is not None else '—'} | " + "; ".join(cells)
                    + f" | {len(values)} | {spread} |")
    if not rows:
        return ""
    return "\n".join([
        "## Seeds", "",
        "Experiments trained again under other seeds (`scripts/long_runs.sh` chains `speed_seeds_*`, folders "
        "`NAME_seedS`), at the iteration the most seeds were evaluated at (the larger on a tie): one run per arm does not rank two "
        "settings, the spread across seeds says how far apart they must be. After ±: the standard error of "
        "the seed's own evaluation (the episodes' spread over the root of their number). A seed decides a run (the same "
        "config trains the same policy) since 2026-12-13; runs started before then, some seed-0 runs among "
        "them, drew their initial weights unseeded. PPO's Adam is fused since 4d3c3a8 (the same update, "
        "rounded differently): a run trained or resumed since then does not repeat an earlier one bit for "
        "bit.", "",
        "| experiment | metric | iteration | each seed | seeds | mean (range) |", "|---|---|---|---|---|---|",
        *rows]) + "\n"


def _hours(h) -> str:
    return "—" if h is None else f"{h:.2f}"


def build_text(recs: dict) -> str:
    rows = []
    for name, what, key, paper, goal in EXPERIMENTS:
        s = summarize(recs, name)
        if s is None:
            rows.append(f"| {what} | `{name}` | not run yet | {fmt(paper, key)} | {goal} | | | | | |")
            continue
        ours = s["eval"].get(key)
        note = "" if s["eval"] else " (not evaluated yet)"
        if "dtw" in key and s["eval"].get("dtw_standing_still") is not None:
            note += f" (standing still: {fmt(s['eval']['dtw_standing_still'], key)})"
        falls = s["eval"].get("fall_rate")
        rows.append(f"| {what} | `{name}` | {fmt(ours, key)}{note} | {fmt(paper, key)} | {goal} | "
                    f"{'' if falls is None else f'{falls:.0%}'} | "
                    f"{s['iterations']} | {s['samples']:,} | {_hours(s['cpu_hours'])} | {s['spec'].get('seed', '')} |")
    return (f"# Results\n\nGenerated by `python scripts/make_results.py` on {date.today().isoformat()} from the run "
            "folders under `runs/train/` (the long runs are started by `scripts/long_runs.sh` and evaluated with "
            "`python main.py eval RUN`) and, for runs whose folder is not on this machine, from the record the "
            "script saved of it in `docs/runs/` when it last saw the folder (see [Runs from their records]"
            "(#runs-from-their-records)). Paper values are from the SMP paper (GPU, 4096 envs, hours of training); "
            "ours are CPU runs on 2 cores, so sample counts are orders of magnitude smaller. "
            "Beside an imitation's tracking error (the body-position error after a time alignment whose "
            "slope stays within [1/2, 2], core/rl/dtw.py) stands what a character holding the rest pose "
            "for as long scores against the same clip: the error of not imitating at all. The error is a mean "
            "per frame lived and the policy's episodes start in the clip's poses, so a policy that falls "
            "soon after can score below standing still without imitating: read it with the fall rate.\n\n"
            "| experiment | run | ours | paper | goal | episodes ending in a fall (eval) | iterations | samples | "
            "CPU hours | seed |\n"
            "|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
            "## SMP beside AMP, AMP-frozen and no prior\n\n"
            "AMP trains its discriminator on the clips during policy training; AMP-frozen reuses the AMP run's "
            "discriminator without updates; no prior uses the task reward alone. All use the SMP run's task, "
            "network sizes and PPO settings.\n\n" + baselines_table(recs))


def eval_history_section(recs: dict) -> str:
    """Every evaluation of each experiment's run, oldest first: does more training help?"""
    lines = ["## Evaluation history", "",
             "Each evaluation of an experiment's run (`python main.py eval RUN` appends one line to the run's "
             "`evals.jsonl`; a run evaluated before that file existed shows its one `eval.json`, and a run "
             "whose record was read back from a results page only the evaluation that page showed): the "
             "experiment's metric at the evaluated iteration, with the fall rate; on 32 episodes unless it says "
             "more (the standard error of a target-speed return is about 0.055 on 32, 0.029 on 128).", "",
             "| run | metric | evaluations (iteration: value, falls) |", "|---|---|---|"]
    seen = set()
    for name, _, key, _, _ in EXPERIMENTS:
        if (name, key) in seen or name not in recs:
            continue
        seen.add((name, key))
        hist = recs[name]["evals"]
        if not hist:
            continue
        cells, repeats = [], []  # an unchanged checkpoint evaluated again (same numbers) counts once, "(x2)"
        for e in hist:
            falls = e.get("fall_rate")
            n = e.get("episodes")
            cell = (f"{e['iteration']}: {fmt(e.get(key), key)}" + (f" on {n} episodes" if n and n != 32 else "")
                    + ("" if falls is None else f", {falls:.0%}"))
            if cells and cells[-1] == cell:
                repeats[-1] += 1
            else:
                cells.append(cell)
                repeats.append(1)
        lines.append(f"| `{name}` | {key} | "
                     + "; ".join(c + (f" (x{n})" if n > 1 else "") for c, n in zip(cells, repeats)) + " |")
    return "\n".join(lines) + "\n"


def progress_section(recs: dict, docs: Path, draw: bool = True) -> str:
    """Where every run stands: start vs end of training, learning curves (PNG; ``draw=False``
    links it without drawing it) and links to the policy media that exist."""
    if not recs:
        return "## Training progress\n\nNo runs yet.\n"
    lines = ["## Training progress", "",
             f"Means over the first and the last {WINDOW} iterations of each run "
             "(episode length in 30 Hz steps; rewards per step). Runs prefixed `zero_init_` are the same "
             "experiments trained with `ppo.actor_init = \"zero\"` (the reference initialization) and "
             "`default_init_target_speed_cpu` the target-speed run started from the rest pose instead of GSI states; "
             "runs prefixed `std005_` were trained with the reference action noise (std 0.05) before the CPU "
             "experiments moved to 0.02 (see `stand_still_std005_cpu` beside `stand_still_cpu`), and runs prefixed "
             "`lr3e4_` with std 0.02 but the actor at Adam 3e-4 before it moved to 1e-4; "
             "all kept for comparison. A name ending `.earlier_<N>it` is an earlier run under that name, "
             "superseded by one started again. CPU hours include any time a run was paused mid-iteration (SIGSTOP) to "
             "free the machine for a benchmark.",
             "", "| run | iterations | samples | episode length (first -> last) | task reward | SMP reward | media |",
             "|---|---|---|---|---|---|---|"]
    curves = []
    for name, rec in sorted(recs.items()):
        media = [f"[{kind}]({p.name})" for kind, p in (("sheet", docs / f"policy_{name}.png"),
                                                        ("video", docs / f"policy_{name}.mp4")) if p.exists()]

        def pair(key: str) -> str:
            a, b = rec["first"].get(key), rec["last"].get(key)
            return "—" if a is None or b is None else f"{a:.3g} -> {b:.3g}"

        lines.append(f"| `{name}` | {rec['iterations']} | {rec['samples']:,} | {pair('episode_length')} | "
                     f"{pair('reward_task_mean')} | {pair('reward_prior_mean')} | {' '.join(media) or '—'} |")
        if rec.get("curve") and rec["curve"]["samples"]:
            curves.append((name, rec["curve"]))
    png = docs / "learning_curves.png"
    if not curves:
        return "\n".join(lines + ["", "(no run here has a learning curve to draw)"]) + "\n"
    try:
        if draw:
            plot_curves(curves, png)
        lines += ["", f"![Learning curves]({png.name})"]
    except ImportError as exc:  # matplotlib missing: the table still stands
        lines += ["", f"(learning curves not drawn: {exc})"]
    return "\n".join(lines) + "\n"


# The learning curves page of the runs whose records were read back from a results page (their
# folders were lost with the machine before records existed), as that page drew them.
ARCHIVED_CURVES = "learning_curves_ba1ec7d.png"


def records_section(recs: dict, fresh: set[str], docs: Path) -> str:
    """Which runs were reported from a saved record rather than their folder, and where those records came from."""
    lines = ["## Runs from their records", ""]
    earlier = sorted(n for n in recs if n not in fresh and ".earlier_" in n)
    absent: dict[str, list[str]] = {}
    for n, r in sorted(recs.items()):
        if n not in fresh and n not in earlier:
            absent.setdefault(r["source"], []).append(n)
    if not absent and not earlier:
        return "\n".join(lines + ["Every run above was read from its folder.", ""])
    if absent:
        lines += ["These runs have no folder with metrics on this machine; the tables above report them from "
                  "`docs/runs/<run>.json`, the record saved when their folder was last read.",
                  "", "| record made from | runs |", "|---|---|"]
        lines += [f"| {src} | {', '.join(f'`{n}`' for n in names)} |" for src, names in absent.items()]
    if earlier:
        lines += ["", "Earlier runs under a name whose folder now holds a run started again: "
                  + ", ".join(f"`{n}`" for n in earlier) + "."]
    if (docs / ARCHIVED_CURVES).exists():
        lines += ["", "The learning curves of the runs whose records were read back from a results page, as that "
                      f"page drew them from their folders: [{ARCHIVED_CURVES}]({ARCHIVED_CURVES})."]
    return "\n".join(lines) + "\n"


def plot_curves(curves: list[tuple[str, dict]], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), dpi=100)
    for name, curve in curves:
        x = np.array(curve["samples"], dtype=float) / 1e6
        for ax, key in zip(axes, CURVE_KEYS):
            y = np.array([np.nan if v is None else v for v in curve[key]], dtype=float)
            ax.plot(x, y, label=name, lw=1.2)
    for ax, title in zip(axes, ("episode length (steps)", "task reward per step", "SMP reward per step")):
        ax.set_title(title + f", mean of {WINDOW} iterations", fontsize=10)
        ax.set_xlabel("samples (millions)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    tmp = png.with_suffix(".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(png)


def build_page(recs: dict, docs: Path, draw: bool = True) -> str:
    """The page from the records, but for its last section (which runs came from records): what the
    committed records alone must rebuild (tests/test_run_record.py)."""
    by_speed, seeds, tracking = reward_by_speed_section(recs), seeds_section(recs), speed_tracking_section(recs)
    lr_sweep = lr_sweep_section(recs)
    return (build_text(recs) + "\n" + eval_history_section(recs) + "\n" + (seeds + "\n" if seeds else "")
            + (tracking + "\n" if tracking else "") + noise_check_section(recs) + "\n"
            + (lr_sweep + "\n" if lr_sweep else "")
            + (by_speed + "\n" if by_speed else "") + progress_section(recs, docs, draw))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", default=str(ROOT / "runs/train"))
    ap.add_argument("--records", default=str(ROOT / "docs/runs"),
                    help="where each run's record is refreshed and read back for runs without a folder")
    ap.add_argument("--out", default=str(ROOT / "docs/results.md"))
    a = ap.parse_args(argv)
    try:
        recs, fresh = collect_records(a.runs, a.records)
    except (SMPError, OSError) as exc:
        print(f"make_results: {exc}", file=sys.stderr)
        return 2
    docs = Path(a.out).parent
    text = build_page(recs, docs) + "\n" + records_section(recs, fresh, docs)
    atomic_write_text(a.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
