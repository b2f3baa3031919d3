"""Prior inspection: the SDS loss at every diffusion timestep, for real and perturbed windows.

The paper's Fig. 4: a good prior gives real motion a low loss at low noise levels and
perturbed motion a higher one; at high noise levels every window looks alike. The result
is plain data (JSON) plus an optional PNG plot, so the studio's inspection panel and the
CLI show the same numbers.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from core.character.humanoid import humanoid
from core.diffusion import perturb
from core.diffusion.sds import sds_losses
from core.files import atomic_write_text, make_folder
from core.motion.features import motion_windows

ENSEMBLE = (22, 15, 8)


def loss_curves(prior, windows: dict[str, np.ndarray], timesteps=None, eps_fn=None, repeats: int = 2,
                seed: int = 0, max_windows: int = 256) -> dict[str, list[float]]:
    """Mean SDS loss per timestep for each named set of raw windows."""
    ts = list(range(prior.schedule.num_steps)) if timesteps is None else list(timesteps)
    g = torch.Generator().manual_seed(seed)
    out = {}
    for name, w in windows.items():
        w = w[:: max(1, len(w) // max_windows)][:max_windows]
        x = prior.normalize(torch.as_tensor(w, dtype=torch.float32))
        L = torch.stack([sds_losses(prior, x, ts, eps_fn=eps_fn, generator=g) for _ in range(repeats)]).mean(0)
        out[name] = L.mean(0).tolist()
    return out


def perturbed_sets(motion, prior, donor_motion=None, seed: int = 0) -> dict[str, np.ndarray]:
    spec = humanoid()
    rng = np.random.default_rng(seed)
    frame = prior.layout.frame  # the windows the prior was trained on: heading or world axes
    real = motion_windows(motion, spec, frame=frame)
    sets = {
        "real": real,
        "noise (0.3 std)": perturb.noisy(real, prior.normalizer.std, 0.3, rng),
        "time warp x2": perturb.time_warped(motion, spec, speed=2.0, frame=frame),
        "frozen frames": perturb.frozen(motion, spec, frame=frame),
        "frozen frames, still": perturb.frozen(motion, spec, still=True, frame=frame),
        "wrong-side mirror": perturb.wrong_mirror(motion, spec, frame=frame),
    }
    if donor_motion is not None:
        sets["other clip's root motion"] = perturb.swapped_root(real, motion_windows(donor_motion, spec, frame=frame),
                                                                prior.layout, rng)
    # Last, so that adding it left the noise draws of the sets before it (and the rows that
    # bench_heldout saved from them) as they were.
    sets["held pose"] = perturb.held_pose(motion, spec, frame=frame)
    return {k: v for k, v in sets.items() if len(v)}


def inspect(prior, motion, out_json: Path | None = None, out_png: Path | None = None,
            donor_motion=None, eps_fn=None, seed: int = 0) -> dict:
    """Loss curves of ``motion`` and its perturbations; ``eps_fn`` (a recipe's ε) defaults to the
    prior's unconditional one, and ``seed`` fixes both the perturbations and the noise draws."""
    curves = loss_curves(prior, perturbed_sets(motion, prior, donor_motion, seed=seed), eps_fn=eps_fn, seed=seed)
    ens = {k: float(np.mean([v[t] for t in ENSEMBLE])) for k, v in curves.items()}
    result = {"motion": motion.name, "timesteps": list(range(prior.schedule.num_steps)),
              "curves": curves, "ensemble_loss": ens, "ensemble_timesteps": list(ENSEMBLE)}
    if out_json is not None:
        atomic_write_text(out_json, json.dumps(result, indent=1))
    if out_png is not None:
        plot_curves(result, out_png)
    return result


def plot_curves(result: dict, out_png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    for name, ys in result["curves"].items():
        ax.plot(result["timesteps"], np.log10(np.maximum(ys, 1e-8)), label=name,
                lw=2.4 if name == "real" else 1.4, color="black" if name == "real" else None)
    for t in result["ensemble_timesteps"]:
        ax.axvline(t, color="0.8", lw=0.8, zorder=0)
    ax.set_xlabel("diffusion timestep (noise level)")
    ax.set_ylabel("log10 SDS loss")
    ax.set_title(f"SDS loss vs noise level: {result['motion']}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out_png = Path(out_png)
    make_folder(out_png.parent)
    fig.savefig(out_png)
    plt.close(fig)
