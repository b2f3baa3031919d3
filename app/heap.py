"""Keeping Python's cyclic garbage collector from freezing the window.

A full (generation 2) collection walks every object the collector tracks. With torch, MuJoCo,
Qt and pyqtgraph loaded the studio holds ~360k of them, and one full collection takes 100-280 ms
on a 2-core machine: the window stops for that long whenever the collector decides to run one.
Objects that live as long as the session (modules, classes, functions) never become garbage,
so once the studio has imported what it will use they move to the permanent generation
(``gc.freeze``), which collections skip. Garbage made afterwards is collected as before.

Only modules are frozen, never a loaded policy: a ``PolicyPlayer`` sits in reference cycles, so
a frozen one would never be freed once stopped (its env, prior and networks leaked per load).
``settle`` therefore runs once, before the window opens, after importing the modules a policy
load would import on first use.
"""
from __future__ import annotations

import gc


# What loading and playing a checkpoint imports (app.policy_player and what it imports lazily).
# The last is torch's: building the prior's denoiser on the meta device (core.diffusion.checkpoint)
# imports it and sympy the first time, ~120k objects that would otherwise stay in every walk.
POLICY_MODULES = ("app.policy_player", "app.policy_stepper", "core.rl.checkpoint", "core.rl.config",
                  "core.rl.trainer", "core.rl.rewards", "core.rl.evaluate", "core.sim.state_init",
                  "core.diffusion.checkpoint", "core.prior.reward", "viewers.heat",
                  "torch.fx.experimental.symbolic_shapes")


def settle() -> None:
    """Import the policy modules, free today's garbage (one full collection: call it where a pause
    does not show, as before the window opens) and freeze everything alive."""
    import importlib

    for name in POLICY_MODULES:
        importlib.import_module(name)
    gc.collect()
    gc.freeze()
