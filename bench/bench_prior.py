"""The motion prior on this machine: speed, time to a usable prior, sample quality, style control.

    python -m bench.bench_prior [--parts abcde] [--budget-min 9] [--style-budget-min 7] [--threads 2]

Parts (each records its own section of docs/benchmarks.md):
  a  training steps/s at batch 512: reference size (256 wide, 2 layers) vs CPU size (128, 1)
  b  SDS windows/s at batch 4096 x 3 stacked timesteps, fp32 vs bf16 autocast, both sizes
  c  a locomotion prior at CPU size trained for a wall-clock budget on locomotion.toml without
     long_walk3; eval-loss curve and ROC-AUC of real vs perturbed long_walk3 windows
  d  256 DDPM samples of that prior vs real windows: foot skating, penetration, joint limits;
     contact sheet docs/prior_samples.png
  e  a style prior (styles_bandai.toml, CPU size, budget); per-style samples judged by the style
     classifier; contact sheet docs/prior_samples_styles.png
  f  the full prior: a prior trained elsewhere, for as long as it takes (``--prior``, by default
     runs/priors/locomotion_holdout_cpu from scripts/long_runs.sh prior_long), judged as c and d
     judge theirs: held-out long_walk3 ROC-AUC, DDPM sample quality, contact sheet
     docs/prior_samples_full.png; no training here
Parts c+d and e may run as two processes at once (``--parts cd`` and ``--parts e``).
Contact sheets need an X display (run under ``xvfb-run -a``).
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from bench.report import fmt_num as _f, record, table
from core.eval.separation import roc_auc as auc

ROOT = Path(__file__).resolve().parent.parent
DATASETS = ROOT / "resources" / "datasets"
WORK = ROOT / "runs" / "bench_prior"
DOCS = ROOT / "docs"
SIZES = {"reference 256x2": (256, 2), "cpu 128x1": (128, 1)}


def _minutes(s: float) -> str:
    return f"{s / 60:.1f} min" if np.isfinite(s) else "an earlier run (--reuse)"


def _shown(p: Path) -> str:
    """A path as the command line would name it: relative to the repository when inside it."""
    try:
        return str(Path(p).resolve().relative_to(ROOT))
    except ValueError:
        return str(p)


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}x" if b and np.isfinite(a) and np.isfinite(b) else "—"


# --- a: training speed ----------------------------------------------------------------------
def part_a(cmd: str) -> dict:
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.schedule import NoiseSchedule

    sched, batch = NoiseSchedule(50), 512
    x = torch.randn(batch, 10, 114)
    nets = {}
    for name, (w, L) in SIZES.items():
        torch.manual_seed(0)
        net = Denoiser(DenoiserConfig(width=w, layers=L))
        nets[name] = (net, torch.optim.AdamW(net.parameters(), lr=2e-4))

    def step(net, opt):
        t = torch.randint(0, 50, (batch,))
        eps = torch.randn_like(x)
        loss = (net(sched.q_sample(x, t, eps), t) - eps).abs().mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()

    best = {k: 0.0 for k in nets}
    for _ in range(3):  # interleaved rounds: both sizes see the same machine load
        for k, (net, opt) in nets.items():
            step(net, opt)
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < 4.0:
                step(net, opt)
                n += 1
            best[k] = max(best[k], n / (time.perf_counter() - t0))
    ref = best["reference 256x2"]
    rows = [[k, f"{nets[k][0].num_parameters() / 1e6:.2f} M", f"{v:.2f}", _ratio(v, ref)] for k, v in best.items()]
    body = table(rows, ["denoiser", "params", "train steps/s @512", "vs reference"]) + \
        "\n\nBest of 3 interleaved rounds of 4 s (random windows, L1 ε-loss, AdamW, grad clip)."
    record("prior_train_speed", "Motion prior: training speed, reference vs CPU size", body, cmd)
    return best


# --- b: SDS inference speed -----------------------------------------------------------------
def part_b(cmd: str) -> dict:
    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.prior import Prior
    from core.diffusion.schedule import NoiseSchedule
    from core.diffusion.sds import sds_losses

    xs = torch.randn(4096, 10, 114)
    rows, out = [], {}
    for name, (w, L) in SIZES.items():
        torch.manual_seed(0)
        net = Denoiser(DenoiserConfig(width=w, layers=L)).eval()
        prior = Prior(net, None, None, NoiseSchedule(50))
        paths = {"network": lambda x, t: net(x, t, None), "folded": prior.eps_fn()}  # eps_fn folds
        variants = [(path, bf16, chunk) for chunk in (4096, 256) for path in paths for bf16 in (False, True)]
        for path, bf16, chunk in variants:  # warm-up
            sds_losses(prior, xs[:512], eps_fn=paths[path], bf16=bf16, chunk=chunk)
        res = {}
        for _ in range(2):  # interleaved rounds, best of each
            for v in variants:
                path, bf16, chunk = v
                t0 = time.perf_counter()
                sds_losses(prior, xs, eps_fn=paths[path], bf16=bf16, chunk=chunk)
                res[v] = max(res.get(v, 0.0), 4096 / (time.perf_counter() - t0))
        ref = sds_losses(prior, xs, eps_fn=paths["network"], generator=torch.Generator().manual_seed(1))
        base = res[("network", False, 4096)]
        out[name] = {}
        for v in variants:
            path, bf16, chunk = v
            got = sds_losses(prior, xs, eps_fn=paths[path], bf16=bf16, chunk=chunk,
                             generator=torch.Generator().manual_seed(1)) if chunk == 4096 else None
            rel = float(((got - ref).abs() / ref.abs().clamp(min=1e-9)).mean()) if got is not None else None
            out[name][f"{path} {'bf16' if bf16 else 'fp32'} {chunk}"] = res[v]
            rows.append([name, path, "bf16 autocast" if bf16 else "fp32", f"{chunk:,}", f"{res[v]:,.0f}",
                         _ratio(res[v], base), "—" if rel is None else ("0" if rel == 0 else f"{rel:.1e}")])
    body = (table(rows, ["denoiser", "path", "precision", "chunk (windows)", "windows/s (4096 x 3 timesteps)",
                         "vs the network, fp32, chunk 4,096", "mean rel. loss diff"])
            + "\n\nOne call = 4096 windows at timesteps (22, 15, 8); a chunk's timesteps run stacked in one forward "
            "(4,096: the reference's chunk; 256: the trainer's reward_chunk). 'network' calls the denoiser module; "
            "'folded' is the inference path every prior uses without gradients (core/diffusion/folded.py: the "
            "timestep's adaLN modulation, gates and 1x1 mixes folded into the linear weights, bf16 weights cast "
            "once). Loss differences against the network in fp32 on the same noise (chunk 4,096). Untrained "
            "weights, best of 2 interleaved rounds.")
    record("prior_sds_speed", "Motion prior: SDS inference, the network vs the folded path, fp32 vs bf16", body, cmd)
    return out


# --- c: a locomotion prior on a wall-clock budget ----------------------------------------------
def _toml_without(src: Path, drop: str, dst: Path) -> Path:
    import tomllib

    doc = tomllib.loads(src.read_text())
    lines = [f'name = "{doc["name"]}_without_{drop}"', ""]
    for c in doc["clips"]:
        if drop in c["file"]:
            continue
        lines.append("[[clips]]")
        lines += [f"{k} = {json.dumps(v) if not isinstance(v, bool) else str(v).lower()}" for k, v in c.items()]
        lines.append("")
    dst.write_text("\n".join(lines))
    return dst


def _budget_train(cfg, lib, budget_s: float, chunk: int, judge=None) -> tuple[object, list[dict], float]:
    """Train in resumed chunks until the wall-clock budget is spent; ``judge(prior)`` after each."""
    from core.diffusion.train import train_prior

    t0, curve, res = time.perf_counter(), [], None
    steps = 0
    over = lambda rec: time.perf_counter() - t0 < budget_s  # noqa: E731  (False stops and saves)
    while time.perf_counter() - t0 < budget_s:
        steps += chunk
        cfg.steps = steps
        res = train_prior(cfg, over, library=lib)
        row = {"step": res.step, "wall_s": time.perf_counter() - t0,
               "eval_loss": next((h["eval_loss"] for h in reversed(res.history) if "eval_loss" in h), float("nan")),
               "steps_per_s": float(np.mean([h["steps_per_s"] for h in res.history]))}
        if judge is not None:
            row |= judge(res.prior)
        curve.append(row)
        print(json.dumps(row), flush=True)
        if res.stopped:
            break
    return res.prior, curve, time.perf_counter() - t0


def _train_cfg(dataset: Path, out: Path, threads: int):
    from core.diffusion.train import TrainConfig

    return TrainConfig(dataset=str(dataset), out=str(out), width=128, layers=1, batch=512, lr=5e-4,
                       ema_start=200, ema_every=5, ema_decay=0.98, eval_every=50, log_every=10,
                       checkpoint_every=10_000_000, threads=threads, progress_bar=False)


def _reused(out: Path):
    """A prior trained by an earlier run of this script, with its metrics.jsonl as the curve."""
    from core.diffusion.checkpoint import load_prior

    recs = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if line.strip()]
    curve = [r for r in recs if "eval_loss" in r]
    print(f"reusing {out} (step {curve[-1]['step']})", flush=True)
    return load_prior(out), curve, float("nan")


MOVING = 0.8  # m/s: windows where the real clip moves this fast (a freeze or a 2x warp then changes it)


# Rows a judge wrote: bumped when what it measures changes, so saved rows of two versions never share a table.
JUDGE_VERSION = 2  # 2: paired[k] beside the AUCs


def _held_out_judge(judged, donor, spec, moving: bool = False):
    """``judge(prior) -> row``: long_walk3's eval loss and the ROC-AUC of real vs perturbed
    long_walk3 windows (every second window, one fixed noise draw). ``paired[k]``: for a
    perturbation that keeps the windows one to one, the fraction whose perturbed version scores a
    higher loss than the real window it came from (each set has its own noise draw), which is what
    a reward's ranking of a policy's own alternatives needs (the AUC also asks that every real
    window score below every perturbed one). With ``moving`` the row
    also has each same-length perturbation's AUC over only the windows whose real root speed
    is >= MOVING: the clip has standing and turning spells where a freeze is hardly a change."""
    from core.diffusion.sds import sds_losses
    from core.diffusion.train import eval_loss
    from core.eval.inspect_prior import perturbed_sets
    from core.motion.features import motion_windows

    g = torch.Generator()

    def judge(prior) -> dict:
        sets = {k: v[::2] for k, v in perturbed_sets(judged, prior, donor_motion=donor, seed=0).items()}
        real_lw3 = motion_windows(judged, spec, frame=prior.layout.frame)
        g.manual_seed(0)
        sc = {k: sds_losses(prior, prior.normalize(torch.as_tensor(v, dtype=torch.float32)),
                            generator=g).mean(1).numpy() for k, v in sets.items()}
        x = torch.as_tensor(prior.normalize(real_lw3), dtype=torch.float32)
        row = {"long_walk3_loss": eval_loss(prior.denoiser, prior.schedule, x, None, "l1")}
        row |= {f"auc[{k}]": auc(sc["real"], v) for k, v in sc.items() if k != "real"}
        row |= {f"paired[{k}]": float(np.mean(v > sc["real"])) for k, v in sc.items()
                if k != "real" and len(v) == len(sc["real"])}
        if moving:
            rv = sets["real"][:, :, prior.layout.slice("root_vel")]
            mv = np.linalg.norm(rv[..., :2], axis=-1).mean(1) >= MOVING
            row["moving_fraction"] = float(mv.mean())
            row |= {f"moving[{k}]": auc(sc["real"][mv], v[mv]) for k, v in sc.items()
                    if k != "real" and len(v) == len(mv)}
        return row

    return judge


def part_c(cmd: str, budget_s: float, threads: int, chunk: int = 100) -> dict:
    import shutil

    from core.motion.library import load_library

    tmp = Path(tempfile.mkdtemp(prefix="bench_prior_"))
    ds = _toml_without(DATASETS / "locomotion.toml", "long_walk3", tmp / "locomotion_without_long_walk3.toml")
    lib = load_library(ds)
    full = load_library(DATASETS / "locomotion.toml")
    judged = next(c.motion for c in full.clips if "long_walk3" in c.source)
    donor = next(c.motion for c in full.clips if "run" in c.source)
    out = WORK / "locomotion_cpu"
    shutil.rmtree(out, ignore_errors=True)
    judge = _held_out_judge(judged, donor, lib.spec)
    prior, curve, wall = _budget_train(_train_cfg(ds, out, threads), lib, budget_s, chunk, judge)
    keys = [k for k in curve[-1] if k.startswith("auc[")]
    rows = [[r["step"], f"{r['wall_s'] / 60:.1f}", f"{r['steps_per_s']:.1f}", _f(r["eval_loss"], 4),
             _f(r["long_walk3_loss"], 4)] + [_f(r[k], 3) for k in keys] for r in curve]
    mean_auc = float(np.mean([curve[-1][k] for k in keys]))
    first = curve[0]["long_walk3_loss"]
    body = (f"CPU size (128x1), batch 512, lr 5e-4, {threads} torch thread(s), trained on locomotion.toml "
            f"without long_walk3 ({len(lib.clips)} clips incl. mirrors) for a {budget_s / 60:.0f}-minute budget: "
            f"**{curve[-1]['step']} steps in {wall / 60:.1f} min**. Eval loss = L1 ε-loss on fixed noise over the "
            "held-out 5 % tail of each training clip; long_walk3 loss = the same on the unseen clip "
            f"(last/first {_ratio(curve[-1]['long_walk3_loss'], first)}). AUC = ROC-AUC of the 3-timestep SDS loss "
            "(22, 15, 8) separating perturbed long_walk3 windows from real ones (1.0 = perfect, 0.5 = chance); "
            f"**final mean AUC {mean_auc:.3f}**.\n\n"
            + table(rows, ["step", "wall min", "steps/s", "eval loss", "long_walk3 loss"] + [k[4:-1] for k in keys]))
    record("prior_locomotion", "Motion prior: a usable locomotion prior on a CPU budget", body, cmd)
    shutil.rmtree(tmp, ignore_errors=True)
    return {"prior": prior, "lib": lib, "judged": judged, "curve": curve}


# --- d: sample quality ----------------------------------------------------------------------
QUALITY_KEYS = ("skate_speed", "contact_fraction", "foot_pen_mean", "foot_pen_max", "body_pen_mean",
                "body_pen_max", "limit_violation_fraction", "limit_excess_mean")


# Below this a measured value is treated as this (m): the goal is samples <= 2x max(real, floor). Clips
# retargeted with their feet put on the floor penetrate ~1e-8 m on average, and a ratio to that says nothing.
QUALITY_FLOORS = {"foot_pen_mean": 1e-3, "body_pen_mean": 1e-3}


def _quality_rows(real: dict, samp: dict) -> list[list[str]]:
    goal = {"contact_fraction": "—", "foot_pen_max": "—", "body_pen_max": "—"}
    rows = []
    for k in QUALITY_KEYS:
        ref = max(real[k], QUALITY_FLOORS.get(k, 0.0))
        r = samp[k] / ref if ref > 0 else (1.0 if samp[k] == 0 else float("inf"))
        ok = goal.get(k) or ("yes" if r <= 2.0 else "no")
        rows.append([k, _f(real[k], 4), _f(samp[k], 4), f"{r:.2f}x" if np.isfinite(r) else "∞", ok])
    return rows


def _sheet(items, out_png: Path) -> str:
    from core.motion.feature_inverse import window_to_motion
    from core.motion.features import feature_layout

    try:
        from viewers.offscreen import contact_sheet

        spec = items[0][2]
        layout = feature_layout(spec)
        contact_sheet([(lab, window_to_motion(spec, layout, w, lab)) for lab, w, _ in items], out_png,
                      frames_per_row=5, cell_width=160, cell_height=220)
        return str(out_png.relative_to(ROOT))
    except Exception as exc:  # no display / GL: the numbers still count
        print(f"contact sheet skipped: {exc}", flush=True)
        return f"(not written: {exc})"


def part_d(cmd: str, c: dict, n: int = 256) -> dict:
    from core.diffusion.sampling import sample_windows
    from core.eval.motion_quality import window_quality

    prior, lib = c["prior"], c["lib"]
    x, _, _ = lib.windows()
    real = x[:: max(1, len(x) // 2048)]
    qr = window_quality(real, lib.spec)
    parts, samp = [], {}
    for sampler, label in (("ddpm", "DDPM, 50 steps (the goal's sampler)"), ("ddim", "DDIM, 10 steps (diagnostic)")):
        t0 = time.perf_counter()
        samp[sampler] = sample_windows(prior, n, sampler, 10, generator=torch.Generator().manual_seed(0)).numpy()
        ts = time.perf_counter() - t0
        qs = window_quality(samp[sampler], lib.spec)
        parts.append(f"**{label}**, {n} samples in {ts:.1f} s:\n\n"
                     + table(_quality_rows(qr, qs), ["metric", "real", "samples", "samples / real", "≤ 2x"]))
    sheet = _sheet([(f"real {i}", real[i * len(real) // 3], lib.spec) for i in range(2)]
                   + [(f"{k} sample {i}", samp[k][i], lib.spec) for k in ("ddpm", "ddim") for i in range(3)],
                   DOCS / "prior_samples.png")
    body = (f"Samples of the part-c prior (step {prior.meta.get('step')}) vs {len(real)} real training windows. "
            f"Goal: each sample metric ≤ 2x the real value. Contact sheet: {sheet} (2 real rows, 3 DDPM, 3 DDIM)."
            "\n\n" + "\n\n".join(parts))
    record("prior_samples", "Motion prior: sample quality (locomotion)", body, cmd)
    return {"real": qr}


# --- e: the style prior ---------------------------------------------------------------------
def part_e(cmd: str, budget_s: float, threads: int, per_style: int = 64, reuse: bool = False,
           style_prior: Path | None = None) -> dict:
    """Style control and sample quality of a style prior: trained here for ``budget_s`` (the 20-minute
    case), or, with ``style_prior``, one trained elsewhere for longer (scripts/long_runs.sh style_long),
    recorded beside it."""
    import shutil

    from core.diffusion.sampling import sample_windows
    from core.eval.motion_quality import window_quality
    from core.eval.style_classifier import ClassifierConfig, train_from_dataset
    from core.motion.library import load_library

    ds = DATASETS / "styles_bandai.toml"
    lib = load_library(ds)
    clf = train_from_dataset(ds, ClassifierConfig(threads=threads), library=lib)
    clf.save(WORK / "style_classifier.safetensors")
    out = WORK / "style_cpu"
    if style_prior is not None:
        prior, curve, wall = _reused(style_prior)
    elif reuse:
        prior, curve, wall = _reused(out)
    else:
        shutil.rmtree(out, ignore_errors=True)
        prior, curve, wall = _budget_train(_train_cfg(ds, out, threads), lib, budget_s, 200)
    torch.set_num_threads(threads)
    acc, samples = {}, {}
    runs = ((1.0, "ddpm"), (2.0, "ddpm"), (1.0, "ddim"))
    for w, smp in runs:
        g = torch.Generator().manual_seed(0)
        for s in lib.styles:
            x = sample_windows(prior, per_style, smp, 10, style=s, cfg_weight=w, generator=g).numpy()
            acc[(s, w, smp)] = clf.accuracy(x, s)
            if (w, smp) == (1.0, "ddpm"):
                samples[s] = x
    real_val = clf.metrics["val_accuracy_per_style"]
    rows = [[s, _f(real_val.get(s, float("nan")), 2)] + [_f(acc[(s, *r)], 2) for r in runs] for s in lib.styles]
    m1, m2, m3 = (float(np.mean([acc[(s, *r)] for s in lib.styles])) for r in runs)
    mr = clf.metrics["val_accuracy"]
    rows.append(["**mean**", _f(mr, 3), f"**{m1:.3f}**", _f(m2, 3), _f(m3, 3)])
    x, _, _ = lib.windows()
    allsamp = np.concatenate(list(samples.values()))
    qr, qs = window_quality(x[:: max(1, len(x) // 2048)], lib.spec), window_quality(allsamp, lib.spec)
    pick = lib.styles[:: max(1, len(lib.styles) // 6)][:6]
    sheet = _sheet([(f"{s} (classified {clf.classify(samples[s][:1])[0][0]})", samples[s][0], lib.spec) for s in pick],
                   DOCS / ("prior_samples_styles.png" if style_prior is None else "prior_samples_styles_long.png"))
    trained = (f"{threads} thread(s), **{curve[-1]['step']} steps in {_minutes(wall)}**" if style_prior is None else
               f"`{_shown(style_prior)}` (scripts/long_runs.sh style_long, resumed across sessions), "
               f"**step {curve[-1]['step']}**")
    body = (f"Style-conditioned prior, CPU size (128x1), on styles_bandai.toml ({len(lib.clips)} clips, 15 styles), "
            f"{trained} (final held-out eval loss "
            f"{_f(curve[-1]['eval_loss'], 4)}, first chunk {_f(curve[0]['eval_loss'], 4)}). {per_style} DDPM samples "
            "per style, judged by the style classifier (MLP, trained in the same run on real windows, validated on "
            "the time tail of every clip). Goal: mean accuracy ≥ 0.80 at CFG weight 1. "
            f"**Mean {m1:.3f} at w=1 ({_ratio(m1, mr)} of the classifier's real held-out accuracy {mr:.3f}), "
            f"{m2:.3f} at w=2; DDIM-10 at w=1: {m3:.3f}**; chance 0.067.\n\n"
            + table(rows, ["style", "real held-out acc.", "DDPM w=1", "DDPM w=2", "DDIM-10 w=1"])
            + "\n\nSample quality over all w=1 samples vs real Bandai windows:\n\n"
            + table(_quality_rows(qr, qs), ["metric", "real", "samples", "samples / real", "≤ 2x"])
            + f"\n\nMean penetrations are compared with max(real, {QUALITY_FLOORS['foot_pen_mean'] * 1000:g} mm): "
            "the retargeted clips have their feet put on the floor and penetrate ~1e-8 m, so a ratio to that is "
            f"meaningless.\n\nContact sheet: {sheet}.")
    if style_prior is None:
        record("prior_style", "Motion prior: style control (Bandai, 15 styles)", body, cmd)
    else:
        record("prior_style_long", "Motion prior: the long-trained style prior (Bandai, 15 styles)", body, cmd)
    return {"mean_acc_w1": m1, "mean_acc_w2": m2, "real_val": mr}


# --- f: the full prior ----------------------------------------------------------------------
def part_f(cmd: str, prior_path: Path, n: int = 256) -> dict:
    from core.diffusion.checkpoint import load_prior
    from core.diffusion.sampling import sample_windows
    from core.eval.motion_quality import window_quality
    from core.motion.library import load_library

    from bench.prior_diagnostics import block_table, excess_channels, stillness_table, timestep_table

    prior = load_prior(prior_path)
    sources = (prior.meta.get("data") or {}).get("sources") or []
    if not sources:
        raise SystemExit(f"{prior_path}: the checkpoint lists no training clips, so it cannot be judged held out")
    if any("long_walk3" in src for src in sources):
        raise SystemExit(f"{prior_path}: the prior was trained on long_walk3; part f judges a prior that never saw it "
                         "(train resources/priors/locomotion_holdout_cpu.toml)")
    full = load_library(DATASETS / "locomotion.toml")
    judged = next(c.motion for c in full.clips if "long_walk3" in c.source)
    donor = next(c.motion for c in full.clips if "run" in c.source)
    row = _held_out_judge(judged, donor, full.spec, moving=True)(prior)
    # The same perturbations of a clip the prior was trained on: what it tells apart where it knows the motion.
    seen = next(c.motion for c in full.clips if "long_walk1" in c.source)
    seen_row = _held_out_judge(seen, donor, full.spec)(prior)  # its "long_walk3_loss" is long_walk1's
    kinds = [k[4:-1] for k in row if k.startswith("auc[")]
    auc_rows = [[k, _f(row[f"auc[{k}]"], 3), _f(row.get(f"moving[{k}]"), 3),
                 "yes" if row[f"auc[{k}]"] >= 0.95 else "no", _f(seen_row[f"auc[{k}]"], 3)] for k in kinds]
    blocks_md = block_table(prior, judged, donor)
    timesteps_md = timestep_table(prior, {"long_walk3": judged, "long_walk1": seen}, donor)
    excess = excess_channels(prior, full.spec, judged, seen)
    names = ("walk", "jog", "run", "zombie_walk", "long_walk1", "long_walk3")
    stillness, still_line = stillness_table(prior, full.spec, {
        k: (next(c.motion for c in full.clips if f"humanoid3d_{k}.txt" in c.source),
            any(f"humanoid3d_{k}.txt" in src for src in sources)) for k in names})
    tds = Path(tempfile.mkdtemp(prefix="bench_prior_")) / "locomotion_without_long_walk3.toml"
    lib = load_library(_toml_without(DATASETS / "locomotion.toml", "long_walk3", tds))
    x, _, _ = lib.windows()
    qr = window_quality(x[:: max(1, len(x) // 2048)], lib.spec)
    t0 = time.perf_counter()
    samples = sample_windows(prior, n, "ddpm", 10, generator=torch.Generator().manual_seed(0)).numpy()
    qs = window_quality(samples, lib.spec)
    real = x[:: max(1, len(x) // 2048)]
    sheet = _sheet([(f"real {i}", real[i * len(real) // 3], lib.spec) for i in range(2)]
                   + [(f"DDPM sample {i}", samples[i], lib.spec) for i in range(4)], DOCS / "prior_samples_full.png")
    tc = prior.meta.get("train_config") or {}
    size = f"{tc.get('width', '?')}x{tc.get('layers', '?')}"
    body = (f"`{_shown(prior_path)}`: width x layers {size}, **step {prior.meta.get('step')}**, trained on "
            f"{len(sources)} clips (incl. mirrors) without long_walk3, EMA decay {tc.get('ema_decay', '?')} every "
            f"{tc.get('ema_every', '?')} steps. This part only judges it"
            + (" (`scripts/long_runs.sh prior_long` trains it for as long as the sessions allow, resuming from its "
               "checkpoint; part c's 20-minute prior is the budget case of the same model)"
               if _shown(prior_path) == "runs/priors/locomotion_holdout_cpu" else "") + ".\n\n"
            f"long_walk3 loss {_f(row['long_walk3_loss'], 4)} (part c's definition). ROC-AUC of the 3-timestep SDS "
            "loss, real vs perturbed long_walk3 windows (goal >= 0.95). The second column is a diagnostic, not the "
            f"goal: only the {row['moving_fraction']:.0%} of windows in which the real clip moves at >= {MOVING} m/s; "
            "in the others the walker stands or turns on the spot, where five frozen frames change little.\n\n"
            + table(auc_rows, ["perturbation", "AUC, all windows", f"AUC, windows moving >= {MOVING} m/s",
                               ">= 0.95", "AUC on long_walk1 (a training clip)"])
            + f"\n\nThe last column is the same test on long_walk1, which the prior was trained on. Real long_walk3 "
            f"windows score {_f(row['long_walk3_loss'], 4)} (part c's loss), real long_walk1 windows "
            f"{_f(seen_row['long_walk3_loss'], 4)}: of two long walks from the same source, the unseen one scores "
            f"{row['long_walk3_loss'] / max(seen_row['long_walk3_loss'], 1e-9):.1f}x the seen one, and a "
            "perturbation has to stand out from that. The prior tells perturbed from real where it knows the motion; "
            f"held out it has {len(lib.clips)} clips to generalize from "
            f"({sum(c.motion.duration for c in lib.clips):.0f} s of walking, jogging and running, mirrors included). "
            f"The channels where long_walk3's squared ε error exceeds long_walk1's most (mean over the three "
            "timesteps and the frames, unseen vs seen): "
            f"{excess}. bench_heldout trains on more data and on offset copies to see which of these "
            "perturbations that teaches."
            + "\n\nEach perturbation's AUC at single diffusion timesteps (the ensemble uses 22, 15 and 8; 4 noise "
            "draws per window): whether any noise level sees what the ensemble misses.\n\n" + timesteps_md
            + "\n\nWhere the loss sees each perturbation: the AUC of each feature block's own share of the "
            "ensemble loss (its channels only; the header gives its share of a frame's channels, i.e. its weight "
            "in the loss). 'all' is the ensemble loss (on another noise draw, so it can differ from the table "
            "above in the third digit).\n\n" + blocks_md
            + "\n\nThe pull toward standing: each clip against itself held still, every window its last frame "
            "with the root not moving (the 'held pose' row above). On its training clips the prior tells a held "
            "pose from the motion, but its scale differs from clip to clip. " + still_line + " A policy's own "
            "windows score worse than the real clips: docs/results.md ('What the SMP reward pays for, by speed') "
            "has each evaluated SMP run's still, slow and moving windows under its prior. Where a policy's still "
            "windows score far below its moving ones, stopping pays it more than moving does, whatever the task "
            "adds. Held out, the held pose against the real clip is the long_walk3 row.\n\n" + stillness
            + f"\n\n{n} DDPM samples (50 steps, {time.perf_counter() - t0:.1f} s) vs real training windows "
            "(goal: each metric <= 2x real):\n\n"
            + table(_quality_rows(qr, qs), ["metric", "real", "samples", "samples / real", "≤ 2x"])
            + f"\n\nContact sheet: {sheet} (2 real rows, 4 DDPM samples).")
    record("prior_full", "Motion prior: the full locomotion prior, held out and sampled", body, cmd)
    return {"row": row, "quality": qs, "real": qr}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="abcde", help="any of abcdef (f is not in the default: it judges a "
                    "prior that scripts/long_runs.sh prior_long trains)")
    ap.add_argument("--budget-min", type=float, default=9.0, help="wall-clock training budget of part c")
    ap.add_argument("--style-budget-min", type=float, default=7.0, help="wall-clock training budget of part e")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reuse", action="store_true", help="part e: judge the style prior of an earlier run")
    ap.add_argument("--style-prior", type=Path, default=None,
                    help="part e: judge this style prior (e.g. runs/priors/styles_bandai_cpu) instead of training one")
    ap.add_argument("--prior", type=Path, default=ROOT / "runs" / "priors" / "locomotion_holdout_cpu",
                    help="part f: the prior to judge (trained without long_walk3)")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    WORK.mkdir(parents=True, exist_ok=True)
    cmd = f"python -m bench.bench_prior --parts {a.parts} --budget-min {a.budget_min:g} " \
          f"--style-budget-min {a.style_budget_min:g} --threads {a.threads}" + (" --reuse" if a.reuse else "") \
          + (f" --prior {_shown(a.prior)}" if "f" in a.parts else "") \
          + (f" --style-prior {_shown(a.style_prior)}" if a.style_prior is not None and "e" in a.parts else "")
    if "a" in a.parts:
        print(part_a(cmd), flush=True)
    if "b" in a.parts:
        print(part_b(cmd), flush=True)
    if "c" in a.parts:
        c = part_c(cmd, a.budget_min * 60, a.threads)
    elif "d" in a.parts:  # d alone: the prior part c left in runs/bench_prior
        from core.motion.library import load_library
        tmp = Path(tempfile.mkdtemp(prefix="bench_prior_")) / "locomotion_without_long_walk3.toml"
        lib = load_library(_toml_without(DATASETS / "locomotion.toml", "long_walk3", tmp))
        c = {"prior": _reused(WORK / "locomotion_cpu")[0], "lib": lib}
    if "d" in a.parts:
        part_d(cmd, c)
    if "e" in a.parts:
        part_e(cmd, a.style_budget_min * 60, a.threads, reuse=a.reuse, style_prior=a.style_prior)
    if "f" in a.parts:
        part_f(cmd, a.prior)


if __name__ == "__main__":
    main()
