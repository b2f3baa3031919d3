"""Motion pipeline throughput over the shared corpus: load, retarget, features.

Baselines in the same run: for loading, reading the files' bytes; for features, the same
feature function called one window at a time (what a naive per-sample dataset would do).
Run: python -m bench.bench_motion
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from bench.report import record, table
from core.character.humanoid import humanoid
from core.motion.bvh import load_bvh
from core.motion.deepmimic import load_deepmimic
from core.motion.features import motion_frame_states, motion_windows, window_features
from core.motion.retarget import find_map, retarget_clip
from core.paths import data_dir


def main() -> int:
    root = data_dir()
    if root is None:
        print("bench_motion: the shared corpus is not available (set SMP_DATA_DIR)")
        return 1
    spec = humanoid()
    dm = sorted((root / "motions/deepmimic").glob("*/humanoid3d_*.txt"))
    bvh = sorted((root / "motions/bandai_namco/data").glob("*.bvh")) + sorted((root / "motions/cmu").glob("*.bvh"))
    files = dm + bvh

    t0 = time.perf_counter()
    nbytes = sum(len(f.read_bytes()) for f in files)
    t_read = time.perf_counter() - t0

    t0 = time.perf_counter()
    dm_motions = [load_deepmimic(f, spec) for f in dm]
    t_dm = time.perf_counter() - t0
    dm_frames = sum(m.num_frames for m in dm_motions)

    t0 = time.perf_counter()
    clips = [load_bvh(f) for f in bvh]
    t_parse = time.perf_counter() - t0
    bvh_frames = sum(c.num_frames for c in clips)
    t0 = time.perf_counter()
    bvh_motions = [retarget_clip(c, find_map(None, c.skeleton.names, Path(c.source)), spec) for c in clips]
    t_ret = time.perf_counter() - t0

    motions = dm_motions + bvh_motions
    t0 = time.perf_counter()
    n_windows = sum(len(motion_windows(m, spec)) for m in motions)
    t_feat = time.perf_counter() - t0

    # Naive baseline: one window per call, on a subset (it is slow), scaled per window.
    sub = motions[:6]
    t0 = time.perf_counter()
    n_naive = 0
    for m in sub:
        bp, br, rv, ra = motion_frame_states(m, spec)
        for k in range(9, bp.shape[0]):
            s = slice(k - 9, k + 1)
            window_features(spec, bp[s], br[s], rv[s], ra[s])
            n_naive += 1
    t_naive = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_batched = sum(len(motion_windows(m, spec)) for m in sub)
    t_batched = time.perf_counter() - t0

    total_frames = dm_frames + bvh_frames
    read_rate = total_frames / t_read  # frames/s if loading cost nothing but reading bytes
    rows = [
        ["read bytes (baseline)", f"{len(files)} files, {nbytes / 1e6:.1f} MB", f"{t_read:.3f}", f"{total_frames / t_read:,.0f}", "1.00"],
        ["DeepMimic load", f"{len(dm)} clips, {dm_frames} frames", f"{t_dm:.3f}", f"{dm_frames / t_dm:,.0f}", f"{(dm_frames / t_dm) / read_rate:.3f}"],
        ["BVH parse", f"{len(bvh)} clips, {bvh_frames} frames", f"{t_parse:.3f}", f"{bvh_frames / t_parse:,.0f}", f"{(bvh_frames / t_parse) / read_rate:.3f}"],
        ["BVH retarget", f"{len(bvh)} clips", f"{t_ret:.3f}", f"{bvh_frames / t_ret:,.0f}", f"{(bvh_frames / t_ret) / read_rate:.3f}"],
        ["features (all clips, 30 Hz windows)", f"{n_windows} windows", f"{t_feat:.3f}", f"{n_windows / t_feat:,.0f} windows/s", ""],
        ["features, one window per call (baseline)", f"{n_naive} windows", f"{t_naive:.3f}", f"{n_naive / t_naive:,.0f} windows/s", "1.00"],
        ["features, batched per clip", f"{n_batched} windows", f"{t_batched:.3f}", f"{n_batched / t_batched:,.0f} windows/s",
         f"{(n_batched / t_batched) / (n_naive / t_naive):.1f}x"],
    ]
    end_to_end = total_frames / (t_dm + t_parse + t_ret + t_feat)
    body = table(rows, ["stage", "work", "seconds", "frames/s", "ratio to baseline"]) + (
        "\n\nLoad ratios are against reading the same files' bytes; the feature ratio is against "
        "the same function called one window at a time."
        f"\n\nEnd to end (load + retarget + features) over the corpus: **{end_to_end:,.0f} source frames/s**.")
    record("motion", "Motion pipeline: load, retarget, features", body, "python -m bench.bench_motion")
    return 0


if __name__ == "__main__":
    sys.exit(main())
