"""What a prior sees of each perturbation, for bench_prior's full-prior part (f): the AUC of each
feature block's share of the loss, the AUC at single diffusion timesteps, the channels where an
unseen clip is new to it, and each clip against itself held still (the pull toward standing).
Each returns Markdown (tables from ``bench.report.table``)."""
from __future__ import annotations

import numpy as np
import torch

from bench.report import fmt_num as _f, table
from core.eval.separation import roc_auc as auc


def block_table(prior, judged, donor) -> str:
    from core.eval.inspect_prior import perturbed_sets
    from core.eval.separation import BLOCKS, block_aucs, channel_share

    sets = {k: v[::2] for k, v in perturbed_sets(judged, prior, donor_motion=donor, seed=0).items()}
    real = sets.pop("real")
    by_kind = block_aucs(prior, real, sets)
    share = channel_share(prior)
    head = ["perturbation"] + [f"{b} ({share[b]:.0%})" for b in BLOCKS] + ["all"]
    return table([[k] + [_f(v[b], 2) for b in (*BLOCKS, "all")] for k, v in by_kind.items()], head)


TIMESTEPS_SEEN = (1, 2, 4, 8, 15, 22, 30, 40)


def timestep_table(prior, clips: dict, donor) -> str:
    """The AUC of each perturbation at single diffusion timesteps, on each clip (4 noise draws each):
    whether any noise level, not only the ensemble's three, sees it."""
    from core.diffusion.sds import sds_losses
    from core.eval.inspect_prior import perturbed_sets

    rows = []
    for name, motion in clips.items():
        sets = {k: v[::2] for k, v in perturbed_sets(motion, prior, donor_motion=donor, seed=0).items()}
        g = torch.Generator().manual_seed(0)
        sc = {k: sds_losses(prior, prior.normalize(torch.as_tensor(v, dtype=torch.float32)).repeat(4, 1, 1),
                            TIMESTEPS_SEEN, generator=g).view(4, -1, len(TIMESTEPS_SEEN)).mean(0).numpy()
              for k, v in sets.items()}
        rows += [[k, name] + [_f(auc(sc["real"][:, i], v[:, i]), 2) for i in range(len(TIMESTEPS_SEEN))]
                 for k, v in sc.items() if k != "real"]
    return table(rows, ["perturbation", "clip"] + [f"t={t}" for t in TIMESTEPS_SEEN])


def excess_channels(prior, spec, held, seen, top: int = 6) -> str:
    """The channels where the unseen clip's ensemble loss exceeds the seen clip's most: where it is new."""
    from core.diffusion.sds import sds_residuals
    from core.motion.features import motion_windows

    names = [""] * prior.layout.per_frame
    for b, start, k in prior.layout.blocks:  # per-body blocks first; the unions joint_rot, key_pos do not rename
        for i in range(k):
            names[start + i] = names[start + i] or f"{b}[{i}]"
    per = []
    for motion in (held, seen):
        x = prior.normalize(torch.as_tensor(motion_windows(motion, spec, frame=prior.layout.frame)[::2],
                                            dtype=torch.float32))
        per.append(sds_residuals(prior, x, generator=torch.Generator().manual_seed(0)).mean(dim=(0, 1, 2)).numpy())
    excess = per[0] - per[1]
    order = np.argsort(-excess)[:top]
    return ", ".join(f"{names[j]} {per[0][j]:.2f} vs {per[1][j]:.2f}" for j in order) + \
        f" (of a mean {per[0].mean():.3f} vs {per[1].mean():.3f}; {excess[order].sum() / excess.sum():.0%} of the excess)"


def stillness_table(prior, spec, clips: dict) -> tuple[str, str]:
    """Each clip's real windows against the same clip held still (perturb.held_pose): the mean
    ensemble SDS loss of both and the AUC of held vs real (below 0.5: the prior scores standing in
    the clip's poses as more natural than the clip's own motion). Also a sentence naming the real
    training clips that score worse than standing in the walk's poses: motions a policy is paid less for
    making, even done perfectly, than for standing in a walking stance."""
    from core.diffusion import perturb
    from core.diffusion.sds import sds_losses

    rows, mean = [], {}
    g = torch.Generator().manual_seed(0)
    for name, (motion, seen) in clips.items():
        sc = []
        for w in (perturb.real_windows(motion, spec, stride=2, frame=prior.layout.frame),
                  perturb.held_pose(motion, spec, stride=2, frame=prior.layout.frame)):
            x = prior.normalize(torch.as_tensor(w, dtype=torch.float32)).repeat(2, 1, 1)
            sc.append(sds_losses(prior, x, generator=g).mean(1).view(2, -1).mean(0).numpy())
        mean[name] = (float(sc[0].mean()), float(sc[1].mean()))
        rows.append([name, "yes" if seen else "no", _f(mean[name][0], 3), _f(mean[name][1], 3),
                     f"{mean[name][1] / mean[name][0]:.2f}", _f(auc(sc[0], sc[1]), 3)])
    still = mean["walk"][1]
    worse = [f"{k} ({v[0]:.3f})" for k, v in mean.items() if k != "walk" and clips[k][1] and v[0] > still]
    line = (f"Standing in the walk's poses scores {still:.3f}; the training clips whose real windows score worse: "
            + (", ".join(worse) if worse else "none") + ".")
    head = ["clip", "trained on", "real: mean loss", "held pose: mean loss", "held / real", "AUC, held vs real"]
    return table(rows, head), line
