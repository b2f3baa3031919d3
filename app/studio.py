"""Opens the studio: the settings, the training queue and its runner, the window, the default clip.

Settings go to the platform's QSettings store under ORGANIZATION/APPLICATION, or to the INI
file named by ``$SMP_STUDIO_SETTINGS`` (tests, portable installs). The training queue lives in
``<runs root>/queue.json`` (runs root: ``$SMP_RUNS_DIR`` or ``runs/studio`` in the project),
so jobs queued or running when the studio closed are there when it opens again. Its runner
runs local jobs here and "ray" jobs on the Ray cluster whose address was last set in the queue
panel (settings key ``queue/ray_address``), unless ``$SMP_RAY_ADDRESS`` or ``make_window``'s
``ray_address`` names another for this session.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from PySide6.QtCore import QSettings

from core.paths import studio_runs_root

MAX_QUIT_AFTER_S = 86400.0  # a day: Qt's timer takes milliseconds in an int
ORGANIZATION = "SMP"
APPLICATION = "SMP Studio"


def studio_settings(path: str | Path | None = None) -> QSettings:
    """An INI file at ``path`` (or ``$SMP_STUDIO_SETTINGS``), else the user's native settings store."""
    path = path or os.environ.get("SMP_STUDIO_SETTINGS")
    if path:
        return QSettings(str(path), QSettings.Format.IniFormat)
    return QSettings(ORGANIZATION, APPLICATION)


def runs_root() -> Path:
    return studio_runs_root()


RAY_ADDRESS_KEY = "queue/ray_address"
WORKER_NICE_KEY = "queue/worker_nice"  # how much lower local training workers run than the studio (0: the same)


def studio_runner(queue, root: str | Path, settings: QSettings, ray_address: str | None = None, **ray_options):
    """Local workers plus, when an address is known, a Ray cluster: ``ray_address``, else
    ``$SMP_RAY_ADDRESS``, else the address saved in ``settings``. Connecting starts in the
    background; a malformed address is a warning, and the studio opens without Ray. Local workers
    run ``settings``' ``WORKER_NICE_KEY`` lower than the studio (default ``WORKER_NICE``)."""
    import warnings

    from core.errors import ConfigError
    from core.jobs.local_runner import LocalRunner
    from core.jobs.runners import Runners
    from core.jobs.worker import WORKER_NICE

    try:
        local = LocalRunner(queue, root, nice=int(settings.value(WORKER_NICE_KEY, WORKER_NICE)))
    except (TypeError, ValueError) as exc:
        warnings.warn(f"settings {WORKER_NICE_KEY}: {exc}; workers run {WORKER_NICE} lower than the studio")
        local = LocalRunner(queue, root, nice=WORKER_NICE)
    runners = Runners(queue, local, ray_options=ray_options)
    if ray_address is None:
        ray_address = os.environ.get("SMP_RAY_ADDRESS") or str(settings.value(RAY_ADDRESS_KEY, "") or "")
    if ray_address:
        try:
            runners.set_ray(ray_address)
        except ConfigError as exc:
            warnings.warn(f"not using Ray: {exc}")
    return runners


def _remember(signal, settings: QSettings, key: str) -> None:
    def save(value) -> None:
        settings.setValue(key, value)
        settings.sync()

    signal.connect(save)


def remember_ray_address(panel, settings: QSettings) -> None:
    """Save each Ray address the queue panel takes, for the next session."""
    _remember(panel.ray_address_changed, settings, RAY_ADDRESS_KEY)


def remember_worker_nice(panel, settings: QSettings) -> None:
    """Save the workers' priority chosen in the queue panel, for the next session."""
    _remember(panel.worker_nice_changed, settings, WORKER_NICE_KEY)


def make_window(settings: QSettings | None = None, root: str | Path | None = None, max_concurrent: int = 1,
                ray_address: str | None = None):
    """A ``StudioWindow`` with its queue at ``<root>/queue.json`` and run folders under ``root``."""
    from app.main_window import StudioWindow
    from core.jobs.queue import JobQueue

    settings = settings or studio_settings()
    root = Path(root) if root is not None else runs_root()
    queue = JobQueue(root / "queue.json", max_concurrent=max_concurrent)
    window = StudioWindow(settings, queue, studio_runner(queue, root, settings, ray_address))
    remember_ray_address(window.queue_panel, settings)
    remember_worker_nice(window.queue_panel, settings)
    from app.heap import settle

    settle()  # before the window shows, so the one full collection is not a visible stall
    return window


def load_default_clip(window) -> bool:
    """Play DeepMimic's walk (shared corpus, else the embedded pybullet copy); False if none is found."""
    from core.motion.embedded import DEFAULT_CLIP, deepmimic_clip_path

    path = deepmimic_clip_path(DEFAULT_CLIP)
    if path is None:
        from app.motion_window import NO_MOTION_HELP

        window.statusBar().showMessage(NO_MOTION_HELP)
        return False
    return window.motions.load(path)


def run_studio(args=None) -> int:
    """Open the studio window playing the default clip; returns the application's exit code."""
    from app.motion_window import _application
    from core.errors import ConfigError

    quit_after = getattr(args, "quit_after", None)
    if quit_after is not None and not 0 <= quit_after <= MAX_QUIT_AFTER_S:  # NaN fails both
        raise ConfigError(f"--quit-after must be a number of seconds in 0..{MAX_QUIT_AFTER_S:g}, got {quit_after}")
    app, _ = _application()
    app.setOrganizationName(ORGANIZATION)
    app.setApplicationName(APPLICATION)
    window = make_window(ray_address=getattr(args, "ray", None))
    load_default_clip(window)
    window.show()
    play = getattr(args, "play", None)
    failed = False  # a scripted run (--quit-after) that could not do what it was asked exits 1
    if play:
        checkpoint = demo_checkpoint(window) if play == "demo" else play
        if checkpoint is None or not window.play_checkpoint(str(checkpoint)):
            print(f"error: cannot play {play!r}: {window.statusBar().currentMessage() or 'no demo checkpoint'}",
                  file=sys.stderr)
            failed = True
        else:
            print(f"playing {checkpoint}", flush=True)
    if quit_after is not None:
        from PySide6.QtCore import QTimer

        def finish() -> None:
            nonlocal failed
            shot = getattr(args, "screenshot", None)
            if shot and not window.grab().save(str(shot)):
                print(f"error: cannot save the screenshot to {shot}", file=sys.stderr)
                failed = True
            window.close()
            app.quit()

        QTimer.singleShot(int(quit_after * 1000), finish)
    code = app.exec()
    return 1 if failed and quit_after is not None and code == 0 else code


def demo_checkpoint(window) -> str | None:
    """The embedded demo checkpoint the checkpoint browser selects on a first run."""
    item = window.checkpoints.tree.currentItem()
    from app.panels.checkpoints import KIND_ROLE, PATH_ROLE

    if item is not None and item.data(0, KIND_ROLE) == "checkpoint" and "demo" in str(item.data(0, PATH_ROLE)):
        return item.data(0, PATH_ROLE)
    from app.panels.checkpoints import DEMO_RUNS, find_runs
    from core.jobs.run_dir import RunDir

    for run in find_runs(DEMO_RUNS):
        p = RunDir(run).latest_checkpoint()
        if p is not None:
            return str(p)
    return None
