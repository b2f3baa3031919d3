"""Dynamic time warping and the DTW-aligned position tracking error for imitation.

The paper compares a policy's motion to its reference clip after DTW alignment, because a
prior-driven policy is not synchronized to the clip's clock. The frame-to-frame cost here is
the mean over bodies of the distance between root-relative body positions, each expressed
in its own frame's heading frame (so where and which way the character walks does not
count, only its pose). The error is the mean cost per simulated frame along the best alignment
whose slope stays between 1/2 and 2, the constraint of the DTW the paper cites (Sakoe and Chiba,
1978): unconstrained, an alignment may hold one reference frame for a whole episode, and a
character standing in one of the clip's poses would score as a perfect imitation.
"""
from __future__ import annotations

import numpy as np

from core.geom import quat


def slope_limited_mean_cost(cost: np.ndarray, subsequence: bool = False) -> float:
    """Mean cost per row of the cheapest alignment in which the reference (columns) advances 0, 1
    or 2 frames for each frame of the query (rows), never 0 twice running: over any two steps the
    slope lies between 1/2 and 2 (Sakoe and Chiba's slope constraint). Every query frame is
    counted once.

    Plain DTW lets a query that stops moving stay on one reference frame for as long as it likes,
    so a held pose copied from the clip scores 0 against the whole clip; here the query has to
    pass through the reference at no less than half its pace. With ``subsequence`` the start and
    end in the reference are free (a cyclic clip at any phase); else the alignment runs from the
    first frame of both to the last. ``inf`` when no such alignment exists (lengths beyond 2:1).
    """
    c = np.asarray(cost, dtype=float)
    if c.ndim != 2 or 0 in c.shape:
        raise ValueError(f"the alignment needs a non-empty 2-D cost matrix, got shape {c.shape}")
    n, m = c.shape
    moved = np.full(m, np.inf)  # best total ending at (i, j), reached by advancing the reference
    held = np.full(m, np.inf)   # ... reached by holding it (0 frames)
    if subsequence:
        moved[:] = c[0]
    else:
        moved[0] = c[0, 0]
    for i in range(1, n):
        arrive = np.minimum(moved, held)
        step1, step2 = np.full(m, np.inf), np.full(m, np.inf)
        step1[1:], step2[2:] = arrive[:-1], arrive[:-2]
        moved, held = c[i] + np.minimum(step1, step2), c[i] + moved
    total = np.minimum(moved, held)
    return float((total.min() if subsequence else total[-1]) / n)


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
    """Time-aligned mean body-position error (m) of a simulated episode against a reference clip,
    the alignment slope-limited (``slope_limited_mean_cost``): the episode may play the clip up to
    twice as slowly or as fast, but not stand on one of its frames.

    With ``cyclic`` the reference is repeated to cover the episode at twice the clip's pace, and
    the episode is matched to its best stretch (any starting phase); otherwise both are aligned
    end to end.
    """
    a = local_body_positions(sim_pos, sim_rot)
    b = local_body_positions(ref_pos, ref_rot)
    if cyclic:
        reps = int(np.ceil(2 * len(a) / len(b))) + 1
        b = np.concatenate([b] * reps)
    return slope_limited_mean_cost(pose_cost(a, b), subsequence=cyclic)
