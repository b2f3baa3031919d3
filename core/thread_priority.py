"""Lower the CPU priority of the calling thread only: helper threads yield to the GUI thread.

On Linux a nice value belongs to each thread (``setpriority(PRIO_PROCESS, tid)``), and threads a
thread starts inherit it: lowering the render thread before it makes its GL context lowers the
software rasterizer's worker threads too. The studio's render and policy threads do their work
in bursts that can fill both cores of a small machine; when the GUI thread wakes for an input
event or a timer, the scheduler then runs it ahead of them instead of giving it a fair share.
Elsewhere (no per-thread nice, or a refusal) the priority stays as it was.
"""
from __future__ import annotations

import os
import sys
import threading

HELPER_THREAD_NICE = 5
"""How much lower than the GUI thread the studio's render and policy-stepping threads run."""


def lower_current_thread(increment: int = HELPER_THREAD_NICE) -> int | None:
    """Raise the calling thread's nice value by ``increment``; the new value, or None where the
    platform has no per-thread priority or refuses (the thread then runs as before)."""
    if increment <= 0 or not sys.platform.startswith("linux") or not hasattr(os, "setpriority"):
        return None
    tid = threading.get_native_id()
    try:
        value = min(19, os.getpriority(os.PRIO_PROCESS, tid) + increment)
        os.setpriority(os.PRIO_PROCESS, tid, value)
        return value
    except OSError:
        return None


def thread_nice(native_id: int | None = None) -> int | None:
    """The nice value of a thread (default: the calling one); None where it cannot be read."""
    if not hasattr(os, "getpriority"):
        return None
    try:
        return os.getpriority(os.PRIO_PROCESS, native_id or threading.get_native_id())
    except OSError:
        return None
