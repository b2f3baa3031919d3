"""How the engine runs torch on a CPU: its thread count, and denormal floats flushed to zero.

Denormals (|x| < 1.2e-38 in float32) take a slow microcode path on x86 unless the FTZ/DAZ flags
are set, and long trainings make them on their own: the AMP discriminator's dead ReLU units
decay towards zero under weight decay. After ~400 iterations of walk imitation its second layer
held ~5,800 denormal weights; a forward of 4096 windows through it took 857 ms instead of 44,
and the run's update 0.7 -> 4.5 s an iteration. Flushing them changes values below 1.2e-38 to
zero, nothing a network can tell apart. The flags belong to a thread: call ``configure`` on the
thread that runs the math.
"""
from __future__ import annotations

import torch


def configure(threads: int | None = None) -> None:
    """``threads`` torch CPU threads (None or 0: leave as is); denormals flushed to zero on this thread."""
    if threads:
        torch.set_num_threads(int(threads))
    torch.set_flush_denormal(True)
