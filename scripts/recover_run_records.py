"""Rebuild run records (docs/runs/<run>.json) from a results page that scripts/make_results.py wrote.

For runs whose folders were lost before records existed: the page's tables hold, for each run,
the evaluated metric, fall rate, iterations, samples, CPU hours and seed (experiments table),
the stand-still checks' settings and evaluation (noise table), and the start and end means of
training (progress table). This reads them back at the precision the page printed them and
writes one record per run, its ``source`` naming the page and the commit it was read from; the
learning curve is not on the page, so such a record has none. It never replaces a record that
exists.

    python scripts/recover_run_records.py --commit ba1ec7d [--page docs/results.md] [--records docs/runs]
"""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "scripts")]

import make_results  # noqa: E402
from core.jobs.run_record import CURVE_KEYS, FORMAT, write_record  # noqa: E402


def _table(text: str, header_start: str) -> list[list[str]]:
    """The rows (cells stripped) of the first markdown table whose header line starts with ``header_start``
    (none if the page has no such table)."""
    lines = text.splitlines()
    i = next((k for k, line in enumerate(lines) if line.startswith(header_start)), None)
    if i is None:  # a page without that section
        return []
    rows = []
    for line in lines[i + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def _num(cell: str) -> float | None:
    m = re.match(r"^-?[\d,]*\.?\d+(e[-+]?\d+)?", cell.replace(",", ""))
    return float(m.group(0)) if m else None


def _int(cell: str) -> int | None:
    v = _num(cell)
    return None if v is None else int(v)


def _pct(cell: str) -> float | None:
    return float(cell[:-1]) / 100.0 if cell.endswith("%") else None


def _pair(cell: str) -> tuple[float | None, float | None]:
    if "->" not in cell:
        return None, None
    a, b = cell.split("->")
    return _num(a.strip()), _num(b.strip())


def _name(cell: str) -> str:
    return cell.strip("`")


def recover(page: str, source: str, warn=print) -> dict[str, dict]:
    """name -> record from the page's tables; a row it cannot read is left out and named by ``warn``."""
    key_of = {what: key for _, what, key, _, _ in make_results.EXPERIMENTS}
    recs: dict[str, dict] = {}

    def rec(name: str) -> dict:
        return recs.setdefault(name, {"format": FORMAT, "run": name, "source": source, "config": {}, "status": None,
                                      "iterations": 0, "samples": 0, "cpu_hours": None, "evals": [],
                                      "first": {}, "last": {}, "curve": None})

    def eval_at(r: dict, iteration: int, samples: int, hours: float | None) -> dict:
        for e in r["evals"]:
            if e["iteration"] == iteration:
                return e
        e = {"iteration": iteration, "samples": samples,
             "trained": {"iterations": iteration, "samples": samples, "cpu_hours": hours}}
        r["evals"].append(e)
        return e

    for what, run, ours, _paper, _goal, falls, its, samples, hours, seed in _table(page, "| experiment | run |"):
        if ours.startswith("not run"):
            continue
        if _num(ours) is None or _int(its) is None or _int(samples) is None:  # e.g. "— (not evaluated yet)"
            warn(f"left out {run} ({what}): no evaluated metric, iterations and samples in its row")
            continue
        if what not in key_of:
            warn(f"left out {run}: experiment {what!r} is not one make_results.py knows")
            continue
        r = rec(_name(run))
        if seed.isdigit():
            r["config"]["seed"] = int(seed)
        e = eval_at(r, _int(its), _int(samples), _num(hours))
        e[key_of[what]] = _num(ours)
        still = re.search(r"standing still: ([\d.]+)", ours)
        if still:
            e["dtw_standing_still"] = float(still.group(1))
        if _pct(falls) is not None:
            e["fall_rate"] = _pct(falls)
    for run, std, its, _length_pair, ret, length, falls, lr in _table(page, "| run | action std |"):
        if _int(its) is None:
            continue
        r = rec(_name(run))
        r["config"]["ppo"] = {"action_std": _num(std), "actor_lr": _num(lr)}
        e = eval_at(r, _int(its), 0, None)
        e.update(normalized_task_return=_num(ret), episode_length=_num(length), fall_rate=_pct(falls))
    for run, its, samples, *pairs, _media in _table(page, "| run | iterations | samples | episode length"):
        if _int(its) is None or _int(samples) is None:
            warn(f"left out the training progress of {run}: no iterations and samples in its row")
            continue
        r = rec(_name(run))
        r["iterations"], r["samples"] = _int(its), _int(samples)
        for key, cell in zip(CURVE_KEYS, pairs):
            r["first"][key], r["last"][key] = _pair(cell)
        for e in r["evals"]:  # the noise table gives no samples: the progress table's, as all its runs end there
            if e["samples"] == 0 and e["iteration"] == r["iterations"]:
                e["samples"] = e["trained"]["samples"] = r["samples"]
    for r in recs.values():
        if not r["iterations"] and r["evals"]:  # evaluated but not in the progress table
            r["iterations"], r["samples"] = r["evals"][-1]["iteration"], r["evals"][-1]["samples"]
        r["evals"].sort(key=lambda e: e["iteration"])
    return recs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--commit", required=True, help="the commit whose results page to read")
    ap.add_argument("--page", default="docs/results.md", help="the page's path in that commit")
    ap.add_argument("--records", default=str(ROOT / "docs/runs"))
    a = ap.parse_args(argv)
    shown = subprocess.run(["git", "show", f"{a.commit}:{a.page}"], cwd=ROOT, capture_output=True, text=True)
    if shown.returncode != 0:
        print(f"recover_run_records: cannot read {a.page} at {a.commit}: {shown.stderr.strip()}", file=sys.stderr)
        return 2
    page = shown.stdout
    generated = re.search(r"Generated by `python scripts/make_results.py` on (\S+)", page)
    source = (f"{a.page} of commit {a.commit} (generated {generated.group(1) if generated else '?'}), "
              "read back at its printed precision after the run folder was lost; no learning curve")
    out = Path(a.records)
    for name, r in sorted(recover(page, source, warn=lambda m: print(m, file=sys.stderr)).items()):
        path = out / f"{name}.json"
        if path.exists():
            print(f"kept {path} (exists)")
            continue
        write_record(path, r)
        print(f"wrote {path}: {r['iterations']} iterations, {len(r['evals'])} evaluation(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
