"""Save a long run in git so that another machine can resume it, or restore one saved so.

    python scripts/save_run.py runs/train/NAME            # -> resources/long_runs/NAME.tar.gz
    python scripts/save_run.py --restore NAME             # -> runs/train/NAME, unless it has checkpoints

Run folders live under runs/ (not in git) and go with the machine: when the machine is replaced,
a run that takes several sessions is lost with it (this happened to the 52M-sample target-speed
runs). The archive holds what resuming needs: the run's spec, metrics, events, evaluations and log,
and its newest checkpoint (optimizers, normalizers, random states, the rollout in flight), but not
its older checkpoints. scripts/long_runs.sh restores a saved run before training it. One archive
per run, replaced by each save: save a run at the end of a session, when it is stopped.
"""
from __future__ import annotations

import argparse
import io
import sys
import tarfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from core.files import atomic_write_bytes  # noqa: E402
from core.jobs.run_dir import RunDir  # noqa: E402

SAVED = ROOT / "resources" / "long_runs"
KEPT = ("spec.json", "metrics.jsonl", "events.jsonl", "evals.jsonl", "eval.json", "log.txt")


def save(run_path: Path, saved: Path = SAVED) -> Path:
    run = RunDir(run_path)
    last = run.latest_checkpoint()
    if last is None:
        raise SystemExit(f"error: {run.path}: no checkpoints to save")
    name = run.path.name
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz", compresslevel=6) as tar:
        for f in KEPT:
            if (run.path / f).is_file():
                tar.add(run.path / f, arcname=f"{name}/{f}")
        tar.add(last, arcname=f"{name}/checkpoints/{last.name}")
    out = saved / f"{name}.tar.gz"
    atomic_write_bytes(out, buf.getvalue())
    print(f"{out}: {name} at {last.name} ({len(buf.getvalue()) / 1e6:.1f} MB)")
    return out


def restore(name: str, runs: Path, saved: Path = SAVED) -> int:
    archive = saved / f"{name}.tar.gz"
    dest = runs / name
    if not archive.is_file():
        return 0  # nothing saved: the run starts (or resumes) as it is
    if RunDir(dest).latest_checkpoint() is not None:
        print(f"{dest}: has checkpoints of its own; {archive} left unpacked")
        return 0
    with tarfile.open(archive, mode="r:gz") as tar:
        members = tar.getmembers()
        if any(not m.name.startswith(f"{name}/") or ".." in Path(m.name).parts or not (m.isfile() or m.isdir())
               for m in members):
            raise SystemExit(f"error: {archive}: holds paths outside {name}/; not unpacked")
        tar.extractall(runs, members=members, filter="data")
    print(f"{dest}: restored from {archive} ({RunDir(dest).latest_checkpoint().name})")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="run folder to save, or with --restore the run's name")
    ap.add_argument("--restore", action="store_true", help="unpack the saved run into --runs (if it has no checkpoints)")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "train"), help="where runs live (default runs/train)")
    ap.add_argument("--saved", default=str(SAVED), help="where the archives live (default resources/long_runs)")
    a = ap.parse_args(argv)
    if a.restore:
        return restore(Path(a.run).name, Path(a.runs), Path(a.saved))
    save(Path(a.run), Path(a.saved))
    return 0


if __name__ == "__main__":
    sys.exit(main())
