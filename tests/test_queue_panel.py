"""The training queue dock over real worker processes (smoke entry: real processes, no PPO)."""
from __future__ import annotations

import os
import signal

import pytest

from core.jobs.local_runner import LocalRunner
from core.jobs.queue import JobQueue, JobSpec

SMOKE = "core.jobs.smoke:train"


def smoke(iterations, dt=0.05) -> JobSpec:
    return JobSpec(entry=SMOKE, iterations=iterations, extra={"seconds_per_iteration": dt})


@pytest.fixture
def panel(qtbot, tmp_path):
    from app.panels.queue import QueuePanel

    q = JobQueue(tmp_path / "queue.json", max_concurrent=2)
    r = LocalRunner(q, tmp_path / "runs")
    p = QueuePanel(q, r, poll_ms=50)
    qtbot.addWidget(p)
    yield p
    p.shutdown()
    r.shutdown(stop_workers=True)


def cell(panel, row, col):
    return panel.model.data(panel.model.index(row, col))


def test_job_runs_with_progress_and_log(qtbot, panel):
    job = panel.add_job(smoke(8))
    assert cell(panel, 0, 1) == "queued" and panel.selected_job() is job
    qtbot.waitUntil(lambda: "nothing logged yet" in panel.log.placeholderText() or bool(panel.log.toPlainText()),
                    timeout=5000)
    assert "Select a job" not in panel.log.placeholderText()  # a selected job's empty log says so
    qtbot.waitUntil(lambda: job.status == "running", timeout=10000)
    qtbot.waitUntil(lambda: panel.runner.progress(job).iteration >= 2, timeout=20000)
    assert "/8" in cell(panel, 0, 2)
    qtbot.waitUntil(lambda: job.status == "finished", timeout=20000)
    assert cell(panel, 0, 2) == "8/8 (100%)"
    qtbot.waitUntil(lambda: "iteration 8" in panel.log.toPlainText(), timeout=5000)
    assert panel.retry_button.isEnabled() and not panel.pause_button.isEnabled()
    panel.table.clearSelection()
    qtbot.waitUntil(lambda: panel.log.placeholderText() == "Select a job to follow its log", timeout=5000)


def test_killed_worker_shows_failed_and_the_gui_answers(qtbot, panel):
    victim = panel.add_job(smoke(400))
    other = panel.add_job(smoke(10))
    qtbot.waitUntil(lambda: victim.status == "running" and other.status == "running", timeout=10000)
    qtbot.waitUntil(lambda: panel.runner.progress(victim).iteration >= 1, timeout=20000)
    os.kill(victim.pid, signal.SIGKILL)
    qtbot.waitUntil(lambda: victim.status == "failed", timeout=10000)
    assert "SIGKILL" in victim.message and cell(panel, 0, 1) == "failed"
    panel.select(victim.id)
    qtbot.waitUntil(lambda: "FAILED" in panel.log.toPlainText(), timeout=5000)
    assert panel.retry_button.isEnabled()
    qtbot.waitUntil(lambda: other.status == "finished", timeout=20000)  # the others went on
    panel.retry_button.click()  # and the GUI still answers
    assert victim.status in ("queued", "running")


def test_pause_and_cancel_from_the_panel(qtbot, panel):
    job = panel.add_job(smoke(400, dt=0.02))
    qtbot.waitUntil(lambda: job.status == "running", timeout=10000)
    panel.select(job.id)
    panel.pause_button.click()
    assert job.status == "paused" and panel.pause_button.text() == "Resume"
    panel.pause_button.click()
    assert job.status == "running"
    panel.cancel_button.click()
    qtbot.waitUntil(lambda: job.status == "cancelled", timeout=15000)


def test_queue_survives_a_restart(qtbot, tmp_path):
    from app.panels.queue import QueuePanel

    q = JobQueue(tmp_path / "queue.json")
    q.set_running_allowed(False)
    q.add_sweep(smoke(3), ["happy", "sad"], [0, 1])
    q2 = JobQueue(tmp_path / "queue.json")
    p = QueuePanel(q2, LocalRunner(q2, tmp_path / "runs"), poll_ms=50)
    qtbot.addWidget(p)
    assert p.model.rowCount() == 4 and not p.run_box.isChecked()
    assert "sweep" in cell(p, 0, 0)
    p.shutdown()


def test_job_dialog_builds_jobs_and_sweeps(qtbot):
    from app.panels.job_dialog import JobDialog, parse_seeds
    from core.errors import ConfigError

    dlg = JobDialog()
    qtbot.addWidget(dlg)
    dlg.task.setCurrentText("steering")
    dlg.recipe.setText("r.json")
    dlg.styles.setText("happy")
    dlg.envs.setValue(16)
    spec = dlg.base_spec()
    assert (spec.task, spec.recipe, spec.style, spec.num_envs) == ("steering", "r.json", "happy", 16)
    assert dlg.sweep_axes() is None
    dlg.sweep.setChecked(True)
    dlg.styles.setText("happy, sad")
    dlg.seeds.setText("0-2, 7")
    assert dlg.sweep_axes() == (["happy", "sad"], [0, 1, 2, 7])
    with pytest.raises(ConfigError, match="seeds"):
        parse_seeds("a-b")


def test_the_worker_nice_box_sets_the_next_workers_priority_and_is_remembered(qtbot, tmp_path, monkeypatch):
    import subprocess

    from PySide6.QtCore import QSettings

    from app.panels.queue import QueuePanel
    from app.studio import WORKER_NICE_KEY, remember_worker_nice, studio_runner

    started = []  # the command lines of the processes started, workers among them
    popen = subprocess.Popen

    def noted_popen(cmd, *args, **kwargs):
        started.append(list(cmd))
        return popen(cmd, *args, **kwargs)

    monkeypatch.setattr(subprocess, "Popen", noted_popen)
    settings = QSettings(str(tmp_path / "settings.ini"), QSettings.Format.IniFormat)
    settings.setValue(WORKER_NICE_KEY, 6)
    q = JobQueue(tmp_path / "queue.json")
    runner = studio_runner(q, tmp_path / "runs", settings, ray_address="")
    p = QueuePanel(q, runner, poll_ms=50)
    qtbot.addWidget(p)
    remember_worker_nice(p, settings)

    def next_worker() -> list:
        job = p.add_job(smoke(1, dt=0.01))
        qtbot.waitUntil(lambda: job.status == "finished", timeout=30000)
        return [c for c in started if "core.jobs.worker" in c][-1]

    try:
        assert not p.worker_nice.isHidden() and p.worker_nice.value() == 6  # what the settings say
        p.worker_nice.setValue(4)
        cmd = next_worker()
        assert cmd[cmd.index("--nice") + 1] == "4"
        p.worker_nice.setValue(0)  # 0: the same priority as the studio
        assert "--nice" not in next_worker()
    finally:
        p.shutdown()
        runner.shutdown(stop_workers=True)
    assert int(settings.value(WORKER_NICE_KEY)) == 0  # the next session starts with it
    assert studio_runner(q, tmp_path / "runs", settings, ray_address="").by_kind["local"].nice == 0


def test_worker_priority_comes_from_the_studio_settings(tmp_path, monkeypatch):
    from PySide6.QtCore import QSettings

    import core.jobs.worker as worker
    from app.studio import WORKER_NICE_KEY, studio_runner

    settings = QSettings(str(tmp_path / "settings.ini"), QSettings.Format.IniFormat)
    q = JobQueue(tmp_path / "queue.json")
    # Not 0 (what conftest sets for studios made in tests): a runner left at 0 would pass then.
    monkeypatch.setattr(worker, "WORKER_NICE", 7)
    default = worker.WORKER_NICE

    def nice() -> int:
        return studio_runner(q, tmp_path / "runs", settings, ray_address="").by_kind["local"].nice

    assert nice() == default
    settings.setValue(WORKER_NICE_KEY, 3)
    assert nice() == 3
    settings.setValue(WORKER_NICE_KEY, 0)
    assert nice() == 0
    settings.setValue(WORKER_NICE_KEY, "high")
    with pytest.warns(UserWarning, match=WORKER_NICE_KEY):
        assert nice() == default
