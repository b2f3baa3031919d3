"""Shared helpers for benchmarks: timing, a machine line, and recording into docs/benchmarks.md.

Each benchmark owns one section of docs/benchmarks.md, delimited by HTML comments, and
rewrites only that section, so the page is always what the last run of each script printed.
"""
from __future__ import annotations

import math
import os
import platform
import re
import time
from datetime import date
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
HEADER = ("# Benchmarks\n\nEvery section below is written by the script it names (`python -m bench.<name>`),"
          " never by hand. Ratios compare against a baseline measured in the same run.\n")


def machine() -> str:
    import torch

    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"Python {platform.python_version()}, torch {torch.__version__} ({torch.get_num_threads()} threads)")


def timeit(fn, repeat: int = 3, min_time: float = 0.5) -> float:
    """Best seconds per call over ``repeat`` rounds of at least ``min_time`` each."""
    best = float("inf")
    for _ in range(repeat):
        n, t0 = 0, time.perf_counter()
        while True:
            fn()
            n += 1
            dt = time.perf_counter() - t0
            if dt >= min_time:
                break
        best = min(best, dt / n)
    return best


def fmt_num(x, d: int = 3) -> str:
    """A table cell: ``x`` to ``d`` decimals, or a dash when there is no finite number."""
    return "—" if x is None or not math.isfinite(x) else f"{x:.{d}f}"


def table(rows: list[list[str]], head: list[str]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def record(name: str, title: str, body: str, command: str) -> None:
    """Replace (or add) section ``name`` of docs/benchmarks.md."""
    from core.files import atomic_write_text

    text = DOC.read_text() if DOC.exists() else HEADER
    block = (f"<!-- bench:{name} -->\n## {title}\n\n`{command}` on {date.today().isoformat()}, "
             f"{machine()}\n\n{body}\n<!-- /bench:{name} -->")
    pat = re.compile(rf"<!-- bench:{name} -->.*?<!-- /bench:{name} -->", re.S)
    text = pat.sub(lambda _: block, text) if pat.search(text) else text.rstrip() + "\n\n" + block + "\n"
    atomic_write_text(DOC, text)
    print(block)
