"""Previews of a recipe: its ε-function on a checked prior, and clips sampled from it.

The prior editor's Preview and Inspect run these off the GUI thread; a script can call them
the same way. ``recipe_eps`` is the one place that turns a recipe into (prior, ε) for a
character, so a preview samples, and an inspection judges with, exactly the ε a policy trained
on the recipe is rewarded with (``compile_recipe``). Every refusal is an ``SMPError`` whose
message says what to change: no prior, a prior for another character, a style the prior
does not know.
"""
from __future__ import annotations

import numpy as np
import torch

from core.character.humanoid import CharacterSpec
from core.errors import ConfigError, MismatchError, SMPError
from core.motion.motion import Motion
from core.prior.recipe import EpsFn, Recipe, compile_recipe, recipe_styles

DEFAULT_SAMPLES = 8
DEFAULT_STEPS = 10  # DDIM steps: a preview needs a glance in seconds, not the full chain


def recipe_eps(recipe: Recipe, spec: CharacterSpec):
    """``(prior, eps_fn)`` of ``recipe`` for ``spec``'s character; SMPError says what does not fit."""
    from core.diffusion.checkpoint import load_prior
    from core.motion.features import feature_layout
    from core.paths import resolve_project_path

    if not recipe.prior:
        raise ConfigError("the recipe names no prior checkpoint; choose one first")
    if recipe.character_id and recipe.character_id != spec.character_id:
        raise MismatchError(f"the recipe is for character {recipe.character_id!r}, "
                            f"the studio shows {spec.character_id!r}")
    prior = load_prior(resolve_project_path(recipe.prior))
    if prior.character_id != spec.character_id:
        raise MismatchError(f"the prior {recipe.prior} was trained for character {prior.character_id!r}, "
                            f"not {spec.character_id!r}; choose a prior trained on this character's motions")
    prior.layout.check_matches(feature_layout(spec, frame=prior.layout.frame))  # samples of either frame preview
    missing = sorted(recipe_styles(recipe.root) - set(prior.styles))
    if missing:
        known = ", ".join(prior.styles) if prior.styles else "none (it is unconditional)"
        raise ConfigError(f"the recipe names style(s) {', '.join(map(repr, missing))} that the prior "
                          f"{recipe.prior} does not have; its styles: {known}")
    return prior, compile_recipe(recipe.root, prior, spec)


def sample_motions(prior, eps_fn: EpsFn, spec: CharacterSpec, n: int = DEFAULT_SAMPLES,
                   steps: int = DEFAULT_STEPS, seed: int = 0, name: str = "sample") -> list[Motion]:
    """``n`` windows drawn with DDIM from ``eps_fn``, each as a short clip at the feature rate."""
    from core.diffusion.sampling import ddim_sample
    from core.motion.feature_inverse import window_to_motion

    if n < 1:
        raise ConfigError(f"the number of samples must be at least 1, got {n}")
    steps = int(steps)
    if not 1 <= steps <= prior.schedule.num_steps:
        raise ConfigError(f"DDIM steps must be in 1..{prior.schedule.num_steps} for this prior, got {steps}")
    g = torch.Generator().manual_seed(int(seed))
    with torch.no_grad():
        x = ddim_sample(eps_fn, prior.schedule, (int(n), prior.window, prior.channels), steps=steps, generator=g)
        windows = prior.denormalize(x).numpy().astype(np.float64)
    if not np.isfinite(windows).all():
        raise SMPError("the prior's samples are not finite (an untrained or diverged prior?)")
    return [window_to_motion(spec, prior.layout, w, name=f"{name} {i + 1}") for i, w in enumerate(windows)]
