"""How well the prior's SDS loss tells real windows from perturbed ones, overall and per feature block.

``roc_auc`` is the single number the prior is judged by (issue 3: >= 0.95 on held-out clips).
``block_aucs`` says where that number comes from: the ensemble loss is a mean over every channel
of every frame, so a perturbation the prior sees clearly in a few channels (the root's path) can
still go unnoticed overall when it makes the many joint channels easier to denoise (a frozen pose
is the easiest signal there is). The breakdown scores each block's own share of the loss.

A block's loss is not only about its own channels: the denoiser reads the whole window, so a wrong
root also raises the error it makes on the joints (a swapped root path scores ~0.97 in the joint
block too). Read a high block AUC as "the loss rises here", not "the perturbation is here".
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from core.diffusion.sds import DEFAULT_TIMESTEPS, sds_residuals

BLOCKS = ("root_pos", "root_rot", "joint_rot", "key_pos", "root_vel", "root_ang")


def roc_auc(neg: np.ndarray, pos: np.ndarray) -> float:
    """ROC-AUC of scores where ``pos`` should score higher than ``neg`` (Mann-Whitney U, ties count half):
    1.0 separates perfectly, 0.5 is chance, below 0.5 ranks them the wrong way round."""
    neg, pos = np.sort(np.asarray(neg, dtype=float).ravel()), np.asarray(pos, dtype=float).ravel()
    if len(neg) == 0 or len(pos) == 0:
        raise ValueError(f"roc_auc needs scores on both sides (got {len(neg)} negatives, {len(pos)} positives)")
    lo = np.searchsorted(neg, pos, "left")
    hi = np.searchsorted(neg, pos, "right")
    return float((lo + 0.5 * (hi - lo)).mean() / len(neg))


@torch.no_grad()
def block_losses(prior, windows: np.ndarray, timesteps: Sequence[int] = DEFAULT_TIMESTEPS,
                 blocks: Sequence[str] = BLOCKS, seed: int = 0, chunk: int = 512) -> dict[str, np.ndarray]:
    """Per window, the ensemble SDS loss restricted to each feature block's channels ``{block: (B,)}``,
    plus ``"all"``: the ensemble loss itself. Raw (unnormalized) windows in; one noise draw per ``seed``."""
    x = prior.normalize(torch.as_tensor(np.asarray(windows), dtype=torch.float32))
    g = torch.Generator().manual_seed(seed)
    per_channel = torch.cat([sds_residuals(prior, x[i:i + chunk], timesteps, generator=g).mean(dim=(1, 2))
                             for i in range(0, len(x), chunk)]).numpy()  # (B, C): mean over timesteps, frames
    out = {b: per_channel[:, prior.layout.slice(b)].mean(1) for b in blocks}
    out["all"] = per_channel.mean(1)
    return out


def block_aucs(prior, real: np.ndarray, perturbed: dict[str, np.ndarray], seed: int = 0,
               blocks: Sequence[str] = BLOCKS) -> dict[str, dict[str, float]]:
    """``{perturbation: {block: AUC}}`` of each block's loss, real vs perturbed (and ``"all"``, the whole loss)."""
    ref = block_losses(prior, real, blocks=blocks, seed=seed)
    result = {}
    for name, w in perturbed.items():
        got = block_losses(prior, w, blocks=blocks, seed=seed)
        result[name] = {b: roc_auc(ref[b], got[b]) for b in (*blocks, "all")}
    return result


def channel_share(prior, blocks: Sequence[str] = BLOCKS) -> dict[str, float]:
    """Each block's fraction of a frame's channels: its weight in the ensemble loss."""
    n = prior.layout.per_frame
    return {b: (prior.layout.slice(b).stop - prior.layout.slice(b).start) / n for b in blocks}
