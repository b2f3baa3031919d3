"""Package the studio's embedded demo from the project's own runs: a prior and one trained policy.

    python scripts/make_demo.py                      # from runs/priors/walk_jog_run_cpu + runs/train/target_speed_cpu
    python scripts/make_demo.py --run runs/train/imitation_walk_cpu --prior runs/priors/clip_walk_cpu \
        --motion-dataset resources/datasets/embedded_walk.toml

Each call ships one run (replacing a shipped run of the same name) with its prior; the demo can
hold several, and the checkpoint browser offers the first by name on a first run.

The runs themselves come from ``scripts/long_runs.sh`` (``speed``: the walk-jog-run prior, then
the target-speed policy; ``walk``: the walk-clip prior, then walk imitation). This script only
repackages them under ``resources/demo/`` so that a fresh clone can play a policy with live SDS
plots: the prior is exported frozen (EMA weights only), the run folder keeps its spec, metrics,
events and one checkpoint, and every path in the configs is rewritten to point at the demo copy
(project-relative, resolved by ``core.paths.resolve_project_path``); ``--motion-dataset`` replaces
the run's reference clips (RSI, the ghost, DTW) with ones a clone without the shared corpus has.
``resources/demo/README.md`` is rewritten from every shipped run's checkpoint and metrics: where
each file came from and the command that made it. The total is checked against the 20 MB budget.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from core.diffusion.checkpoint import checkpoint_file, export_prior  # noqa: E402
from core.errors import SMPError  # noqa: E402
from core.files import atomic_write_text  # noqa: E402
from core.jobs.run_dir import RunDir  # noqa: E402
from core.jobs.run_record import wall_seconds  # noqa: E402
from core.rl.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402

DEMO = ROOT / "resources" / "demo"
BUDGET_MB = 20.0


def project_relative(raw: str) -> str:
    """An absolute path inside the project as a project-relative one; anything else unchanged."""
    if not raw:
        return raw
    p = Path(raw)
    try:
        return str(p.resolve().relative_to(ROOT)) if p.is_absolute() else raw
    except ValueError:
        return raw


def rewrite_config(cfg: dict, prior_rel: str, out_rel: str, motion_dataset: str | None = None) -> dict:
    cfg = dict(cfg)
    cfg["prior"] = prior_rel
    cfg["out"] = out_rel
    for k in ("motion_dataset", "recipe"):
        cfg[k] = project_relative(cfg.get(k, ""))
    if motion_dataset is not None:
        cfg["motion_dataset"] = project_relative(str((ROOT / motion_dataset).resolve()))
    return cfg


def pick_checkpoint(run: RunDir, which: str) -> Path:
    if which == "best":
        if not run.best_path.exists():
            raise SystemExit(f"error: {run.path} has no best.safetensors; use --checkpoint latest")
        return run.best_path
    if which == "latest":
        p = run.latest_checkpoint()
        if p is None:
            raise SystemExit(f"error: {run.path} has no checkpoints")
        return p
    p = Path(which)
    if not p.exists():
        raise SystemExit(f"error: checkpoint {p} does not exist")
    return p


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--prior", default="runs/priors/walk_jog_run_cpu", help="prior folder or file to ship")
    ap.add_argument("--run", default="runs/train/target_speed_cpu", help="training run folder to ship")
    ap.add_argument("--checkpoint", default="latest", help="'latest', 'best' or a checkpoint file of the run")
    ap.add_argument("--name", help="demo name (default: the run's config name without _cpu)")
    ap.add_argument("--motion-dataset", help="dataset TOML (project-relative) to ship as the run's reference clips, "
                    "e.g. resources/datasets/embedded_walk.toml (clips that need no shared corpus)")
    args = ap.parse_args(argv)
    if args.motion_dataset and not (ROOT / args.motion_dataset).is_file():
        raise SystemExit(f"error: motion dataset {args.motion_dataset} does not exist")

    run = RunDir(ROOT / args.run if not Path(args.run).is_absolute() else args.run)
    spec = run.read_spec()
    if spec is None:
        raise SystemExit(f"error: {run.path} is not a training run folder (no spec.json)")
    src_prior = checkpoint_file(ROOT / args.prior if not Path(args.prior).is_absolute() else args.prior)
    if not src_prior.exists():
        raise SystemExit(f"error: prior {src_prior} does not exist; train it first (scripts/long_runs.sh)")
    name = args.name or spec["config"].get("name", run.path.name).removesuffix("_cpu")
    ckpt = pick_checkpoint(run, args.checkpoint)

    prior_dst = DEMO / "priors" / Path(src_prior).parent.name.removesuffix("_cpu") / "prior.safetensors"
    run_dst = RunDir(DEMO / "runs" / name)
    prior_rel, out_rel = str(prior_dst.relative_to(ROOT)), str(run_dst.path.relative_to(ROOT))
    try:
        if Path(src_prior).resolve() != prior_dst.resolve():  # a run trained on the demo's own prior ships it as is
            export_prior(src_prior, prior_dst)
        header, st, rng, tensors = load_checkpoint(ckpt)
    except SMPError as exc:
        raise SystemExit(f"error: {exc}") from None
    header = dict(header)
    header["config"] = rewrite_config(header["config"], prior_rel, out_rel, args.motion_dataset)
    for k in ("actor_opt_groups", "critic_opt_groups"):
        header.pop(k, None)  # save_checkpoint writes them again from the optimizer states

    if run_dst.path.exists():
        shutil.rmtree(run_dst.path)
    run_dst.create()
    it = int(header["iteration"])
    # Playback needs the networks only: the optimizer moments (two thirds of the file) stay behind,
    # so the demo plays but cannot be trained further (a new run can start from its config).
    st = {**st, "actor_opt": {**st["actor_opt"], "state": {}}, "critic_opt": {**st["critic_opt"], "state": {}}}
    command = " ".join(["python scripts/make_demo.py", "--prior", args.prior, "--run", args.run, "--checkpoint",
                        args.checkpoint] + (["--name", args.name] if args.name else [])
                       + (["--motion-dataset", args.motion_dataset] if args.motion_dataset else []))
    source = str(run.path.relative_to(ROOT)) if run.path.is_relative_to(ROOT) else str(run.path)
    header["demo"] = {"source": source, "prior_source": args.prior, "command": command, "optimizer_state": "left out"}
    save_checkpoint(run_dst.checkpoint_path(it), st, header, rng, tensors)
    spec = dict(spec)
    spec["config"] = rewrite_config(spec["config"], prior_rel, out_rel, args.motion_dataset)
    run_dst.write_spec(spec)
    rows = [r for r in run.metrics() if r["iteration"] <= it]
    atomic_write_text(run_dst.metrics_file, "".join(json.dumps(r) + "\n" for r in rows))
    atomic_write_text(run_dst.events_file, json.dumps({"event": "finished", "iteration": it,
                                                       "reason": "demo", "source": source}) + "\n")

    atomic_write_text(DEMO / "README.md", readme())
    total_mb = sum(f.stat().st_size for f in DEMO.rglob("*") if f.is_file()) / 1e6
    print(f"demo written to {DEMO.relative_to(ROOT)}: {total_mb:.1f} MB")
    if total_mb > BUDGET_MB:
        print(f"error: the demo is {total_mb:.1f} MB, over the {BUDGET_MB:.0f} MB budget", file=sys.stderr)
        return 1
    return 0


def run_section(run: RunDir) -> str:
    """What one shipped run is, read back from its own checkpoint and metrics."""
    ckpt = run.latest_checkpoint()
    header = load_checkpoint(ckpt)[0]
    cfg, demo = header["config"], header.get("demo", {})
    it = int(header["iteration"])
    rows = [r for r in run.metrics() if r["iteration"] <= it]
    last = rows[-1] if rows else {}
    hours = sum(wall_seconds(r) for r in rows) / 3600
    prior = ROOT / cfg["prior"]
    refs = f"; reference clips `{cfg['motion_dataset']}`" if cfg.get("motion_dataset") else ""
    return f"""## `{run.path.relative_to(ROOT)}`

`{demo.get('command', '(command not recorded)')}`

- policy: the run `{demo.get('source', '?')}` at iteration {it} ({header.get('samples', 0):,} samples,
  {hours:.2f} hours of rollout, reward and update time on one core), task `{cfg['task']}`{refs},
  without its optimizer state (it plays; it does not resume). At that iteration: mean episode
  length {last.get('episode_length', float('nan')):.1f} steps, mean task reward
  {last.get('reward_task_mean', float('nan')):.3f} and mean SMP reward {last.get('reward_prior_mean', float('nan')):.3f}
  per step.
- prior: `{cfg['prior']}`, from `{demo.get('prior_source', '?')}` exported frozen (EMA weights only,
  `python main.py prior export`), trained for {export_step(prior)} steps.
"""


def readme() -> str:
    from app.panels.checkpoints import find_runs

    runs = [RunDir(p) for p in find_runs(DEMO / "runs")]
    total_mb = sum(f.stat().st_size for f in DEMO.rglob("*") if f.is_file()) / 1e6
    return ("# The embedded demo\n\n"
            "Generated by `scripts/make_demo.py` (one call per run, below); do not edit by hand. The studio's\n"
            "checkpoint browser lists `runs/` under this folder beside your own runs and selects the first, so\n"
            "the first click on a fresh clone plays a policy with live SDS plots. See docs/results.md for how far\n"
            "each is from the paper.\n\n"
            + "\n".join(run_section(r) for r in runs)
            + f"\nTotal size: {total_mb:.1f} MB (budget {BUDGET_MB:.0f} MB).\n")


def export_step(prior_file: Path) -> int:
    from core.diffusion.checkpoint import load_prior

    return int(load_prior(prior_file).meta.get("step") or 0)


if __name__ == "__main__":
    sys.exit(main())
