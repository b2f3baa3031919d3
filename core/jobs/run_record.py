"""A run's record: what the results report about a training run, small enough to commit.

A run folder (checkpoints, per-iteration metrics, logs) stays out of git and lives only on the
machine that trained it; when that machine goes, so do its numbers. A record is the part of a
run folder that docs/results.md is made of: the resolved config, every evaluation with the
training it cost (iterations, samples, CPU hours up to the evaluated checkpoint), the episode
length and rewards at the start and the end of training, and a smoothed learning curve.
``scripts/make_results.py`` refreshes the record of every run folder it finds
(``docs/runs/<run>.json``) and reports a run whose folder is gone from its record.

A record made from a folder says so (``source`` = "run folder"); one rebuilt from an older
generated results page says where it came from instead and has no curve.
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

from core.errors import DataError
from core.files import atomic_write_text
from core.jobs.run_dir import RunDir

FORMAT = 1
WINDOW = 20          # iterations averaged for the start and end of training, and for the curve
CURVE_POINTS = 200   # at most this many points of each curve
CURVE_KEYS = ("episode_length", "reward_task_mean", "reward_prior_mean")
# How far each PPO update moved the policy: in a record's curve too, since 2026-12-13 (older records lack them)
PPO_CURVE_KEYS = ("kl", "clip_frac")
FROM_FOLDER = "run folder"
# The evaluation results the results page prints as numbers (core/rl/evaluate.py).
EVAL_METRICS = ("normalized_task_return", "normalized_task_return_std", "task_reward_per_step", "episode_length",
                "fall_rate", "success_rate", "success_ever_rate", "dtw_position_error", "dtw_standing_still",
                "style_accuracy")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _scalars(d: dict) -> dict:
    """The scalar entries of an evaluation (per-env and per-episode lists stay in the run folder)."""
    return {k: v for k, v in d.items() if v is None or isinstance(v, (str, bool)) or _number(v)}


def _mean(rows: list[dict], key: str) -> float | None:
    vals = [r[key] for r in rows if _number(r.get(key))]
    return sum(vals) / len(vals) if vals else None


# A row's wall-clock parts. Older rows lack the last two: time_gsi before 2026-12-13 (GSI refreshes went
# uncounted), time_setup before the evening of that day (a start's cost, carried by the first row after it).
TIME_KEYS = ("time_rollout", "time_reward", "time_update", "time_gsi", "time_setup")


def wall_seconds(row: dict) -> float:
    """A metrics row's wall-clock seconds: its rollout, reward, update and GSI parts, and the cost of
    the start before it when it is the first row of one."""
    return sum(float(row.get(k) or 0.0) for k in TIME_KEYS)


def _curve(rows: list[dict]) -> dict:
    """Moving means over WINDOW iterations, at most CURVE_POINTS of them, against samples."""
    k = min(WINDOW, len(rows))
    if k == 0:
        return {"samples": [], **{key: [] for key in CURVE_KEYS + PPO_CURVE_KEYS}}
    ends = list(range(k - 1, len(rows)))
    if len(ends) > CURVE_POINTS:
        step = (len(ends) - 1) / (CURVE_POINTS - 1)
        ends = sorted({ends[round(i * step)] for i in range(CURVE_POINTS)})
    out = {"samples": [int(rows[e]["samples"]) for e in ends]}
    for key in CURVE_KEYS + PPO_CURVE_KEYS:
        col = []
        for e in ends:
            m = _mean(rows[e - k + 1:e + 1], key)
            col.append(None if m is None else float(f"{m:.5g}"))
        out[key] = col
    return out


def _origin(first_row: dict) -> str:
    """A fingerprint of a run's first metrics row: a resumed run keeps that row, a run started
    again under the same name writes a new one (its timings differ)."""
    return hashlib.sha1(json.dumps(first_row, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _positive_int(v, default: int = 1) -> int:
    return int(v) if isinstance(v, int) and not isinstance(v, bool) and v >= 1 else default


def record_from_run(run: RunDir) -> dict | None:
    """The record of a run folder, or None if it has no metrics yet."""
    rows = [r for r in run.metrics() if isinstance(r.get("iteration"), int) and isinstance(r.get("samples"), int)]
    if not rows:
        return None
    spec = run.read_spec() or {}
    cfg = spec.get("config", spec) if isinstance(spec, dict) else {}  # the resolved config is under "config"
    cfg = cfg if isinstance(cfg, dict) else {}
    threads = max(_positive_int(cfg.get("threads")), _positive_int(cfg.get("torch_threads")))
    evals = []
    for ev in run.evals():
        if not isinstance(ev.get("iteration"), int):
            continue
        upto = [r for r in rows if r["iteration"] <= ev["iteration"]]
        wall = sum(wall_seconds(r) for r in upto)
        trained = {"iterations": upto[-1]["iteration"] if upto else 0, "samples": upto[-1]["samples"] if upto else 0,
                   "cpu_hours": wall * threads / 3600.0}
        evals.append({**_scalars(ev), "trained": trained})
    wall = sum(wall_seconds(r) for r in rows)
    return {"format": FORMAT, "run": run.path.name, "source": FROM_FOLDER, "origin": _origin(rows[0]),
            "config": cfg, "status": run.status(), "iterations": rows[-1]["iteration"], "samples": rows[-1]["samples"],
            "cpu_hours": wall * threads / 3600.0, "evals": evals,
            "first": {k: _mean(rows[:WINDOW], k) for k in CURVE_KEYS},
            "last": {k: _mean(rows[-WINDOW:], k) for k in CURVE_KEYS},
            "curve": _curve(rows)}


def write_record(path: str | Path, record: dict) -> bool:
    """Write a record atomically; returns False (and leaves the file alone) when it holds it already."""
    path = Path(path)
    text = json.dumps(record, indent=1, sort_keys=True, allow_nan=False) + "\n"
    if path.exists() and path.read_text(encoding="utf-8") == text:
        return False
    atomic_write_text(path, text)
    return True


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _number_or_none(v) -> bool:
    return v is None or _number(v)


def read_record(path: str | Path) -> dict:
    """Load and check a record; a bad one raises DataError naming the file and the field."""
    path = Path(path)
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"cannot read the run record ({exc})") from None
    except json.JSONDecodeError as exc:
        raise DataError(path, f"not a JSON run record ({exc.msg})", where=f"line {exc.lineno}") from None
    if not isinstance(rec, dict):
        raise DataError(path, f"a run record must be a JSON object, not {type(rec).__name__}")
    if rec.get("format") != FORMAT:
        raise DataError(path, f"is {rec.get('format')!r}; this version reads run records of format {FORMAT}",
                        where="field 'format'")

    def need(ok: bool, where: str, what: str, value) -> None:
        if not ok:
            raise DataError(path, f"must be {what}, got {value!r:.60}", where=where)

    for key, kind in (("run", str), ("source", str), ("config", dict), ("evals", list), ("first", dict),
                      ("last", dict)):
        need(isinstance(rec.get(key), kind), f"field '{key}'", f"a {kind.__name__}", rec.get(key))
    for key in ("iterations", "samples"):
        need(_int(rec.get(key)), f"field '{key}'", "an integer", rec.get(key))
    need(_number_or_none(rec.get("cpu_hours")), "field 'cpu_hours'", "a number or null", rec.get("cpu_hours"))
    need(isinstance(rec["config"].get("ppo", {}), dict), "field 'config.ppo'", "an object", rec["config"].get("ppo"))
    for side in ("first", "last"):
        for k, v in rec[side].items():
            need(_number_or_none(v), f"field '{side}.{k}'", "a number or null", v)
    for i, ev in enumerate(rec["evals"]):
        need(isinstance(ev, dict), f"evals[{i}]", "an object", ev)
        need(_int(ev.get("iteration")), f"evals[{i}].iteration", "an integer", ev.get("iteration"))
        trained = ev.get("trained")
        need(isinstance(trained, dict), f"evals[{i}].trained", "an object", trained)
        for k in ("iterations", "samples"):
            need(_int(trained.get(k)), f"evals[{i}].trained.{k}", "an integer", trained.get(k))
        need(_number_or_none(trained.get("cpu_hours")), f"evals[{i}].trained.cpu_hours", "a number or null",
             trained.get("cpu_hours"))
        for k, v in ev.items():
            if k in EVAL_METRICS:
                need(_number_or_none(v), f"evals[{i}].{k}", "a number or null", v)
            elif k != "trained":
                need(v is None or isinstance(v, (str, bool)) or _number(v), f"evals[{i}].{k}",
                     "a number, string, boolean or null", v)
    curve = rec.get("curve")
    if curve is not None:
        need(isinstance(curve, dict) and isinstance(curve.get("samples"), list), "field 'curve'",
             f"an object of lists 'samples', {', '.join(map(repr, CURVE_KEYS))}", curve)
        need(all(_int(v) for v in curve["samples"]), "field 'curve.samples'", "a list of integers", curve["samples"])
        for k in CURVE_KEYS + tuple(k for k in PPO_CURVE_KEYS if k in curve):
            col = curve.get(k)
            need(isinstance(col, list) and len(col) == len(curve["samples"]), f"field 'curve.{k}'",
                 f"a list as long as curve.samples ({len(curve['samples'])})", col)
            need(all(_number_or_none(v) for v in col), f"field 'curve.{k}'", "a list of numbers or nulls", col)
    return rec


def _same_run(old: dict, new: dict) -> bool:
    return old["source"] == FROM_FOLDER and old.get("origin") == new["origin"]


def _archive(path: Path, old: dict) -> None:
    """Move an earlier run's record aside as <run>.earlier_<N>it[_k].json, never over another."""
    stem = f"{path.stem}.earlier_{old['iterations']}it"
    target, k = path.with_name(f"{stem}.json"), 2
    while target.exists():
        target, k = path.with_name(f"{stem}_{k}.json"), k + 1
    path.replace(target)


def collect_records(runs: str | Path, records: str | Path) -> tuple[dict[str, dict], set[str]]:
    """Refresh the record of every run folder under ``runs`` in ``records``, then load them all.

    Returns (name -> record, the names read from a folder just now); a run without a folder (or
    with one that holds no metrics yet) is reported from the record saved the last time it was seen.
    A folder holding another run than its saved record (started again under the same name: its
    first metrics row differs) moves that record aside as ``<run>.earlier_<N>it.json`` rather
    than overwrite it; a resumed run (the same first row, maybe fewer rows) refreshes it."""
    runs, records = Path(runs), Path(records)
    out: dict[str, dict] = {}
    if runs.is_dir():
        for folder in sorted(p for p in runs.iterdir() if p.is_dir()):
            rec = record_from_run(RunDir(folder))
            if rec is None:
                continue
            path = records / f"{folder.name}.json"
            if path.exists() and not _same_run(read_record(path), rec):
                _archive(path, read_record(path))
            write_record(path, rec)
            out[folder.name] = rec
    fresh = set(out)
    if records.is_dir():
        for f in sorted(records.glob("*.json")):
            if f.stem not in out:
                out[f.stem] = read_record(f)
    return out, fresh
