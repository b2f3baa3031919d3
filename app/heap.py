"""Keeping Python's cyclic garbage collector from freezing the window.

A full (generation 2) collection walks every object the collector tracks. With torch, MuJoCo,
Qt and pyqtgraph loaded the studio holds ~360k of them, and one full collection takes 100-280 ms
on a 2-core machine: the window stops for that long whenever the collector decides to run one.
Objects that live as long as the session (modules, classes, a loaded policy) never become
garbage, so after startup and after each load they move to the permanent generation
(``gc.freeze``), which collections skip. Garbage made afterwards is collected as before.
"""
from __future__ import annotations

import gc


def settle(collect: bool = False) -> None:
    """Freeze what is alive now. ``collect`` first frees today's garbage (a full collection:
    only where a pause does not show, as before the window opens); without it nothing is walked,
    and the few cycles that happen to be unreachable at this moment are kept (a small leak)."""
    if collect:
        gc.collect()
    gc.freeze()
