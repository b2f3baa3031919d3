"""How the engine's torch math runs on the CPU: denormal floats flushed to zero, and a block's threads.

Denormals (|x| < 1.2e-38 in float32) take a slow microcode path on x86 unless the FTZ/DAZ flags
are set, and long trainings make them on their own: the AMP discriminator's dead ReLU units
decay towards zero under weight decay. After ~400 iterations of walk imitation its second layer
held ~5,800 denormal weights; a forward of 4096 windows through it took 857 ms instead of 44,
and the run's update 0.7 -> 4.5 s an iteration. Flushing them changes values below 1.2e-38 to
zero, nothing a network can tell apart.

The flags belong to a thread and are process state a caller may not expect changed (Hypothesis,
for one, refuses to run with them set), so ``denormals_flushed`` sets them only for the duration
of a training or evaluation call (a ``with`` block or a decorator) and clears them after; calls
may nest.
"""
from __future__ import annotations

import threading
from contextlib import contextmanager

import torch

_depth = threading.local()


@contextmanager
def denormals_flushed():
    """Denormals flushed to zero on this thread inside the block (and on again only when it ends
    the outermost such block: the thread's default, off, comes back)."""
    depth = getattr(_depth, "n", 0)
    if depth == 0:
        torch.set_flush_denormal(True)
    _depth.n = depth + 1
    try:
        yield
    finally:
        _depth.n = depth
        if depth == 0:
            torch.set_flush_denormal(False)


@contextmanager
def torch_threads(n: int):
    """torch's intra-op thread count set to ``n`` inside the block (0: left as it is), then restored.

    The threads torch adds run with the floating-point flags they started with, not this thread's:
    denormals are not flushed in their share of the work (``denormals_flushed`` sets this thread's)."""
    old = torch.get_num_threads()
    if n and n != old:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n and n != old:
            torch.set_num_threads(old)
