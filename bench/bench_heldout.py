"""What the training data does to a prior's held-out separation of real and perturbed motion.

    python -m bench.bench_heldout [--steps 5000] [--workers 2]

Issue 3's goal is a ROC-AUC >= 0.95 of the ensemble SDS loss on windows of a clip the prior
never saw (long_walk3) against their perturbations. bench_prior part f finds the held-out
prior far weaker than on a training clip. This script asks whether that is a shortage of data,
by training the same CPU-size prior for the same number of steps on five datasets, and on
base's data under two other normalizer floors:

  base         locomotion.toml without long_walk3 (the prior of bench_prior parts c and f)
  offsets      base, plus two copies of every clip with each ball joint turned by a constant
               random rotation of 8 degrees std per axis (the dataset's [augment] table): the
               three long walks hold their feet at three different angles, and long_walk3's is
               outside the other two's range
  bandai       base, plus the 45 Bandai Namco walks, runs and dashes, retargeted (their style
               labels dropped: the prior is unconditional, as base's)
  bandai+off   both: base and Bandai, each clip with two offset copies
  speeds       base, plus every clip played at 0.8, 0.9, 1.1 and 1.25 times its speed (the
               dataset's [augment] speeds): the same poses at other speeds, so that a window's
               speed has to be read from how far the body moves rather than from its poses
  std0.05, std0.02
               base's data, with the normalizer's floor on each channel's std lowered from the
               reference's 0.2 (the prior config's normalizer_std_min). Under 0.2 most channels
               are floored: root position (real std 0.04-0.10), root rotation, 63 of 84 joint
               channels; there the ε target is mostly noise and the window's own motion is a
               small part of it. The root-position block alone tells frozen frames from real
               ones (bench_prior part f), and a lower floor gives it full weight

Each row: the unseen clip's loss, the AUC of every perturbation on it, and the same
perturbations' AUC on long_walk1 (a training clip). Variants train in parallel processes, one
torch thread each; seeds are fixed, so the numbers do not depend on the machine's load.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import tempfile
import time
import tomllib
from datetime import date
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from bench.bench_prior import DATASETS, JUDGE_VERSION, _f, _held_out_judge, _toml_without, _train_cfg
from bench.report import record, table

VARIANTS = {
    "base": {"bandai": False, "augment": None},
    "offsets": {"bandai": False, "augment": {"joint_offset_deg": 8.0, "copies": 2, "seed": 0}},
    "bandai": {"bandai": True, "augment": None},
    "bandai+off": {"bandai": True, "augment": {"joint_offset_deg": 8.0, "copies": 2, "seed": 0}},
    "speeds": {"bandai": False, "augment": {"speeds": [0.8, 0.9, 1.1, 1.25]}},
    "std0.05": {"bandai": False, "augment": None, "std_min": 0.05},
    "std0.02": {"bandai": False, "augment": None, "std_min": 0.02},
}


def _value(v) -> str:
    return str(v).lower() if isinstance(v, bool) else json.dumps(v)


def _dataset(name: str, variant: dict, folder: Path) -> Path:
    """The variant's dataset file: base's clips, Bandai's without their style labels, an [augment] table."""
    clips = tomllib.loads(_toml_without(DATASETS / "locomotion.toml", "long_walk3", folder / "base.toml")
                          .read_text())["clips"]
    if variant["bandai"]:
        clips += [{"file": c["file"], "map": c["map"], "content": c["content"]}
                  for c in tomllib.loads((DATASETS / "styles_bandai.toml").read_text())["clips"]]
    lines = [f'name = "heldout_{name}"', ""]
    if variant["augment"]:
        lines += ["[augment]"] + [f"{k} = {_value(v)}" for k, v in variant["augment"].items()] + [""]
    for c in clips:
        lines += ["[[clips]]"] + [f"{k} = {_value(v)}" for k, v in c.items()] + [""]
    out = folder / f"{name.replace('+', '_')}.toml"
    out.write_text("\n".join(lines))
    return out


def run_variant(name: str, steps: int) -> dict:
    import torch

    from core.diffusion.train import train_prior
    from core.motion.library import load_library

    torch.set_num_threads(1)
    folder = Path(tempfile.mkdtemp(prefix=f"bench_heldout_{name.replace('+', '_')}_"))
    ds = _dataset(name, VARIANTS[name], folder)
    lib = load_library(ds)
    cfg = _train_cfg(ds, folder / "prior", 1)
    cfg.steps = steps
    cfg.normalizer_std_min = VARIANTS[name].get("std_min", cfg.normalizer_std_min)
    t0 = time.perf_counter()
    prior = train_prior(cfg, None, library=lib).prior
    minutes = (time.perf_counter() - t0) / 60
    full = load_library(DATASETS / "locomotion.toml")
    clip = {k: next(c.motion for c in full.clips if Path(c.source).stem == f"humanoid3d_{k}")
            for k in ("long_walk3", "long_walk1", "run")}
    held = _held_out_judge(clip["long_walk3"], clip["run"], full.spec)(prior)
    seen = _held_out_judge(clip["long_walk1"], clip["run"], full.spec)(prior)
    return {"variant": name, "clips": len(lib.clips), "seconds": lib.total_seconds, "minutes": minutes,
            "held": held, "seen": seen, "judge": JUDGE_VERSION}


WORK = Path(__file__).resolve().parent.parent / "runs" / "bench_heldout"


def _summary(rows: list[dict]) -> str:
    """What the table says, computed from it: each dataset against base, held out and seen."""
    base = next((r for r in rows if r["variant"] == "base"), None)
    if base is None:
        return ""
    frozen = "auc[frozen frames]"
    out = []
    for r in rows:
        if r is base:
            continue
        out.append(f"- {r['variant']}: long_walk3 loss {base['held']['long_walk3_loss']:.3f} -> "
                   f"{r['held']['long_walk3_loss']:.3f}; frozen frames held out {base['held'][frozen]:.3f} -> "
                   f"{r['held'][frozen]:.3f}, on long_walk1 {base['seen'][frozen]:.3f} -> {r['seen'][frozen]:.3f}")
    return ("Each variant against base (a lower unseen-clip loss: the prior fits the unseen clip's real windows "
            "more closely):\n\n"
            + "\n".join(out) + "\n\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--reuse", action="store_true",
                    help="report the rows an earlier run with these --steps saved, without training")
    a = ap.parse_args()
    import torch

    torch.set_num_threads(1)  # the header's thread count: each variant's process uses one
    names = [v for v in a.variants.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variant(s) {unknown}; known: {list(VARIANTS)}")
    if not names:
        raise SystemExit("--variants names none")
    saved = WORK / f"rows_{a.steps}.json"
    kept = {r["variant"]: r for r in json.loads(saved.read_text())} if saved.exists() else {}
    stale = [v for v, r in kept.items() if r.get("judge", 1) != JUDGE_VERSION]
    if stale:  # another judge measured them: they would not compare with this one's rows
        print(f"{saved}: dropping rows of {stale}, judged by version {[kept[v].get('judge', 1) for v in stale]}, "
              f"not {JUDGE_VERSION}", flush=True)
        kept = {v: r for v, r in kept.items() if v not in stale}
    if a.reuse:
        missing = [v for v in names if v not in kept]
        if missing:
            raise SystemExit(f"{saved}: no saved rows for {missing}; run them without --reuse first")
    else:
        run_cmd = f"python -m bench.bench_heldout --steps {a.steps} --workers {a.workers} --variants {','.join(names)}"
        with ProcessPoolExecutor(a.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            kept |= {r["variant"]: r | {"command": run_cmd, "date": date.today().isoformat()}
                     for r in pool.map(run_variant, names, [a.steps] * len(names))}
        from core.files import atomic_write_text

        WORK.mkdir(parents=True, exist_ok=True)
        atomic_write_text(saved, json.dumps(list(kept.values()), indent=1))  # the other variants' rows stay
        names = [v for v in VARIANTS if v in kept]  # report every variant trained at these steps
    rows = [kept[v] for v in names]
    for r in rows:
        print(json.dumps(r), flush=True)
    # Every perturbation any row has, in the judge's order; a row judged before one was added shows "—".
    kinds = list(dict.fromkeys(k[4:-1] for r in rows for k in r["held"] if k.startswith("auc[")))
    held = [[r["variant"], str(r["clips"]), f"{r['seconds']:.0f}", _f(r["held"]["long_walk3_loss"], 4)]
            + [_f(r["held"].get(f"auc[{k}]"), 3) for k in kinds] for r in rows]
    seen = [[r["variant"], _f(r["seen"]["long_walk3_loss"], 4)] + [_f(r["seen"].get(f"auc[{k}]"), 3) for k in kinds]
            for r in rows]
    paired_kinds = list(dict.fromkeys(k[7:-1] for r in rows for k in r["held"] if k.startswith("paired[")))
    paired = [[r["variant"]] + [_f(r[side].get(f"paired[{k}]"), 3) for side in ("held", "seen") for k in paired_kinds]
              for r in rows]
    body = (f"CPU-size prior (128x1, batch 512, lr 5e-4, one torch thread), **{a.steps} steps** on each dataset "
            "(the module docstring describes them); ROC-AUC of the 3-timestep SDS loss (22, 15, 8), real vs "
            "perturbed windows, one fixed noise draw (goal >= 0.95 held out).\n\n"
            "Held out: long_walk3, which no variant trains on.\n\n"
            + table(held, ["dataset", "clips", "seconds", "long_walk3 loss"] + kinds)
            + "\n\nSeen: long_walk1, which every variant trains on.\n\n"
            + table(seen, ["dataset", "long_walk1 loss"] + kinds) + "\n\n"
            + ("Paired: the fraction of windows whose perturbed version scores a higher loss than the real "
               "window it was made from, for the perturbations that keep windows one to one; "
               "unseen long_walk3, then seen long_walk1. The AUC asks more: that every real window score below "
               "every perturbed one, across windows of very different difficulty.\n\n"
               + table(paired, ["dataset"] + [f"{k}, unseen" for k in paired_kinds]
                       + [f"{k}, seen" for k in paired_kinds]) + "\n\n")
            + _summary(rows)
            + "The frozen-frames column is the one to read across the rows: whether the perturbation the "
            "held-out prior misses is one that more data, augmentation or another normalizer floor would "
            "teach it.")
    by_run: dict[str, list[str]] = {}
    for r in rows:
        by_run.setdefault(f"`{r['command']}` on {r['date']}" if "command" in r else "an earlier run", []).append(r["variant"])
    body = ("Rows trained by " + "; ".join(f"{k} ({', '.join(v)})" for k, v in by_run.items())
            + f", saved in {saved.relative_to(WORK.parent.parent)} (`--reuse` reports them again).\n\n" + body)
    cmd = f"python -m bench.bench_heldout --steps {a.steps} --workers {a.workers}" + \
          (f" --variants {a.variants}" if names != list(VARIANTS) else "") + (" --reuse" if a.reuse else "")
    record("prior_heldout_data", "Motion prior: held-out separation against the training data", body, cmd)


if __name__ == "__main__":
    main()
