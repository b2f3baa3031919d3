"""Shared test helpers.

Two kinds of test need something outside the repo. Both skip on a user's machine that lacks
it, and fail under CI (env CI set), where a skip would hide a broken setup:
  - ``@pytest.mark.data`` / the ``shared_data`` fixture: the shared mocap corpus
    (``$SMP_DATA_DIR``, default ``../shared/data``);
  - ``@pytest.mark.gl`` / ``require_display()``: an X display with OpenGL (scripts/test starts
    Xvfb when there is none).
Qt fixtures come from pytest-qt (``qtbot``).
"""
from __future__ import annotations

import os
import resource
from pathlib import Path

import pytest

# Qt aborts the process when it finds no display; widget tests without GL still run offscreen.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def in_ci() -> bool:
    """True when running under CI, where a missing prerequisite is a failure, not a skip."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def _unavailable(reason: str) -> None:
    if in_ci():
        pytest.fail(f"{reason} (CI is set, so this is a failure, not a skip)", pytrace=False)
    pytest.skip(reason)


def require_display() -> None:
    """Skip (fail under CI) unless an X display is available for GL."""
    if not os.environ.get("DISPLAY"):
        _unavailable("needs an X display for OpenGL: set DISPLAY or run ./scripts/test")


def require_shared_data() -> Path:
    """The shared mocap corpus folder; skip (fail under CI) when it is absent."""
    from core.paths import data_dir

    d = data_dir()
    if d is None:
        _unavailable(
            "needs the shared mocap corpus: set SMP_DATA_DIR or place it at ../shared/data"
        )
    return d


def pytest_runtest_setup(item: pytest.Item) -> None:
    # Markers are enough: a test marked gl or data needs no fixture to be guarded.
    if item.get_closest_marker("gl") is not None:
        require_display()
    if item.get_closest_marker("data") is not None:
        require_shared_data()


@pytest.fixture(autouse=True)
def _studio_workers_at_the_tests_priority(monkeypatch):
    """A studio made in a test starts its workers at the test's own priority: tests run niced
    already, and on a machine busy with other work a worker ten steps lower still, its session
    lowered with it, gets almost no CPU and the test times out (test_queue checks the lowering)."""
    import core.jobs.worker as worker

    monkeypatch.setattr(worker, "WORKER_NICE", 0)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared mocap corpus folder (read-only; write into ``tmp_path`` instead)."""
    return require_shared_data()


@pytest.fixture
def tmp_run_dir(tmp_path: Path) -> Path:
    """An empty folder to use as a run directory."""
    d = tmp_path / "run"
    d.mkdir()
    return d


def _vm_size_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


@pytest.fixture(scope="module")
def address_space_cap():
    """Cap this process's address space while fuzzing: a loader that tries to allocate gigabytes
    fails the test with MemoryError instead of taking the machine's memory (restored after)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    vm = _vm_size_bytes()
    if vm:
        cap = vm + (3 << 30)  # 3 GiB above what the process had mapped
        if hard != resource.RLIM_INFINITY:
            cap = min(cap, hard)
        resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
