"""Save a long run in git so that another machine can resume it, or restore one saved so.

    python scripts/save_run.py runs/train/NAME            # -> resources/long_runs/NAME.tar.gz
    python scripts/save_run.py --restore NAME             # -> runs/train/NAME, unless it has checkpoints

Run folders live under runs/ (not in git) and go with the machine: when the machine is replaced,
a run that takes several sessions is lost with it (this happened to the 52M-sample target-speed
runs). The archive holds what resuming needs: the run's spec, metrics, events, evaluations and log,
its newest checkpoint (optimizers, normalizers, random states, the rollout in flight) and its best
one, but not its older checkpoints. Not its prior either: a run whose prior lives under runs/ is
saved with a warning (a new machine retrains that prior, and the resumed run's reward changes).
scripts/long_runs.sh restores a saved run before training it. One archive per run, replaced by
each save: save a run when it is stopped (a run that trains is refused), at the end of a session.
"""
from __future__ import annotations

import argparse
import io
import shutil
import sys
import tarfile
import tempfile
import time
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
    if run.locked():
        raise SystemExit(f"error: {run.path}: a trainer is running there; stop it first (its newest checkpoint "
                         "would be saved while the next is written)")
    prior = str(((run.read_spec() or {}).get("config") or {}).get("prior") or "")
    if prior.startswith("runs/") or "/runs/" in prior:
        print(f"warning: {run.path}: its prior {prior} is not in git; on a new machine it is trained again, and "
              "the resumed run's reward changes with it", file=sys.stderr)
    name = run.path.name
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz", compresslevel=6) as tar:
        for f in KEPT:
            if (run.path / f).is_file():
                tar.add(run.path / f, arcname=f"{name}/{f}")
        tar.add(last, arcname=f"{name}/checkpoints/{last.name}")
        if run.best_path.is_file():
            tar.add(run.best_path, arcname=f"{name}/checkpoints/{run.best_path.name}")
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
    runs.mkdir(parents=True, exist_ok=True)
    # Unpacked beside its place, then moved there whole: an interrupted restore leaves no half
    # run (a truncated checkpoint in dest would count as the run's own and block every later restore).
    staging = Path(tempfile.mkdtemp(prefix=f".restore-{name}-", dir=runs))
    try:
        with tarfile.open(archive, mode="r:gz") as tar:
            members = tar.getmembers()
            if any((m.name != name and not m.name.startswith(f"{name}/")) or ".." in Path(m.name).parts
                   or not (m.isfile() or m.isdir()) for m in members):
                raise SystemExit(f"error: {archive}: holds paths outside {name}/; not unpacked")
            tar.extractall(staging, members=members, filter="data")
        last = RunDir(staging / name).latest_checkpoint()
        if last is None:
            raise SystemExit(f"error: {archive}: holds no checkpoint of {name}; not unpacked")
        if dest.exists():  # a folder with no checkpoints (a start that never got to one): kept aside
            aside = dest.with_name(f"{name}.before-restore-{time.strftime('%Y%m%d-%H%M%S')}")
            dest.rename(aside)
            print(f"{dest}: had no checkpoints; moved to {aside.name}")
        (staging / name).rename(dest)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    print(f"{dest}: restored from {archive} ({last.name})")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="run folder to save, or with --restore the run's name")
    ap.add_argument("--restore", action="store_true",
                    help="unpack the saved run into --runs (if it has no checkpoints)")
    ap.add_argument("--runs", default=str(ROOT / "runs" / "train"), help="where runs live (default runs/train)")
    ap.add_argument("--saved", default=str(SAVED), help="where the archives live (default resources/long_runs)")
    a = ap.parse_args(argv)
    if a.restore:
        return restore(Path(a.run).name, Path(a.runs), Path(a.saved))
    save(Path(a.run), Path(a.saved))
    return 0


if __name__ == "__main__":
    sys.exit(main())
