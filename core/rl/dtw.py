"""Dynamic time warping and the DTW-aligned position tracking error for imitation.

The paper compares a policy's motion to its reference clip after DTW alignment, because a
prior-driven policy is not synchronized to the clip's clock. The frame-to-frame cost here is
the mean over bodies of the distance between root-relative body positions, each expressed
in its own frame's heading frame (so where and which way the character walks does not
count, only its pose). The error is the mean cost along the optimal warping path.
"""
from __future__ import annotations

import numpy as np

from core.geom import quat


def dtw(cost: np.ndarray, subsequence: bool = False) -> tuple[float, list[tuple[int, int]]]:
    """Optimal monotone alignment of a cost matrix ``(n, m)``: (total cost, path of (i, j) pairs).

    Plain DTW aligns both sequences end to end. With ``subsequence`` the first sequence is
    matched to the best-fitting stretch of the second (free start and end in j), which is
    what a cyclic reference needs: the policy may begin at any phase of the clip.
    """
    c = np.asarray(cost, dtype=float)
    if c.ndim != 2 or 0 in c.shape:
        raise ValueError(f"dtw needs a non-empty 2-D cost matrix, got shape {c.shape}")
    n, m = c.shape
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0.0
    if subsequence:
        D[0, :] = 0.0
    for i in range(1, n + 1):
        prev, row, ci = D[i - 1], D[i], c[i - 1]
        diag_up = np.minimum(prev[:-1], prev[1:])  # (m,) best of (i-1, j-1) and (i-1, j)
        for j in range(1, m + 1):
            row[j] = ci[j - 1] + min(diag_up[j - 1], row[j - 1])
    j = int(np.argmin(D[n, 1:])) + 1 if subsequence else m
    total = float(D[n, j])
    i = n
    path = [(i - 1, j - 1)]
    while i > 1 or (j > 1 and not subsequence):
        steps = [(i - 1, j - 1), (i - 1, j), (i, j - 1)]
        if subsequence and i == 1:
            break
        i, j = min((s for s in steps if s[0] >= 1 and s[1] >= 1), key=lambda s: D[s])
        path.append((i - 1, j - 1))
    return total, path[::-1]


def dtw_mean_cost(cost: np.ndarray, subsequence: bool = False) -> float:
    """Mean frame cost along the optimal path (the tracking error when ``cost`` is a pose error)."""
    total, path = dtw(cost, subsequence)
    return total / len(path)


def local_body_positions(body_pos: np.ndarray, body_rot: np.ndarray) -> np.ndarray:
    """Body positions relative to the root, in the root's heading frame: ``(T, B, 3)``."""
    rel = body_pos - body_pos[:, :1]
    hinv = quat.heading_inv_quat(body_rot[:, 0])
    return quat.rotate(np.broadcast_to(hinv[:, None], rel.shape[:-1] + (4,)), rel)


def pose_cost(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n, m)`` mean over bodies of ||a_i - b_j|| for local body positions a (n, B, 3), b (m, B, 3)."""
    return np.linalg.norm(a[:, None] - b[None, :], axis=-1).mean(axis=-1)


def tracking_error(sim_pos: np.ndarray, sim_rot: np.ndarray, ref_pos: np.ndarray, ref_rot: np.ndarray,
                   cyclic: bool = True) -> float:
    """DTW-aligned mean body-position error (m) of a simulated episode against a reference clip.

    With ``cyclic`` the reference is repeated to one clip longer than the episode and the
    episode is matched to its best stretch (any starting phase); otherwise both are aligned
    end to end.
    """
    a = local_body_positions(sim_pos, sim_rot)
    b = local_body_positions(ref_pos, ref_rot)
    if cyclic:
        reps = int(np.ceil(len(a) / len(b))) + 1
        b = np.concatenate([b] * reps)
    return dtw_mean_cost(pose_cost(a, b), subsequence=cyclic)
