"""Studio responsiveness: viewer frames/s at 960x540 and the longest event-loop stall while
two training workers run. Needs a display (run under xvfb-run).

Baseline in the same run: the same viewer with no workers. A stall is the lateness of a
5 ms QTimer (time between ticks minus 5 ms); goal <= 50 ms. Frame rate goal >= 60 fps on
this machine's software GL.
Run: xvfb-run -a -s "-screen 0 1920x1080x24" python -m bench.bench_studio
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

from bench.report import record, table


def measure(app, window, seconds: float) -> tuple[float, float, float]:
    """(frames/s, longest stall ms, 99th percentile stall ms) over ``seconds`` of real time."""
    from PySide6.QtCore import QElapsedTimer, QTimer

    stalls: list[float] = []
    clock = QElapsedTimer()
    clock.start()
    last = [clock.nsecsElapsed()]

    def tick():
        now = clock.nsecsElapsed()
        stalls.append(max(0.0, (now - last[0]) / 1e6 - 5.0))
        last[0] = now

    probe = QTimer()
    probe.setInterval(5)
    probe.timeout.connect(tick)
    probe.start()
    painter = QTimer()
    painter.setInterval(0)
    painter.timeout.connect(window.view.update)  # ask for frames as fast as GL delivers them
    painter.start()
    frames = [0]

    def swapped():
        frames[0] += 1

    window.view.frameSwapped.connect(swapped)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        app.processEvents()
    dt = time.perf_counter() - t0
    probe.stop()
    painter.stop()
    window.view.frameSwapped.disconnect(swapped)
    s = sorted(stalls[5:]) or [0.0]
    return frames[0] / dt, s[-1], s[int(0.99 * (len(s) - 1))]


def main() -> int:
    from PySide6.QtWidgets import QApplication

    from viewers.mujoco_view import configure_gl_format

    configure_gl_format()
    app = QApplication.instance() or QApplication(sys.argv[:1])
    from app.studio import load_default_clip, make_window
    from core.jobs.queue import JobSpec

    root = tempfile.mkdtemp(prefix="smp-bench-studio-")
    window = make_window(root=root, max_concurrent=2)
    window.resize(1400, 900)
    window.show()
    load_default_clip(window)
    for _ in range(50):
        app.processEvents()
        time.sleep(0.01)
    view_size = (window.view.width(), window.view.height())
    window.view.resize(960, 540)
    window.view.setFixedSize(960, 540)
    for _ in range(20):
        app.processEvents()
    idle = measure(app, window, 6.0)
    for seed in (0, 1):
        window.queue_panel.queue.add(JobSpec(task="target_speed", w_prior=0.0, w_task=1.0, num_envs=16, iterations=400, seed=seed))
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 8.0:  # let both workers start and train
        app.processEvents()  # the queue panel's timer polls the runner
    running = sum(j.status == "running" for j in window.queue_panel.queue.jobs)
    busy = measure(app, window, 8.0)
    window.queue_panel.runner.shutdown(stop_workers=True)
    window.close()
    rows = [["viewer only (baseline)", f"{idle[0]:.1f}", f"{idle[1]:.0f}", f"{idle[2]:.0f}"],
            [f"two training workers ({running} running)", f"{busy[0]:.1f}", f"{busy[1]:.0f}", f"{busy[2]:.0f}"]]
    body = table(rows, ["condition", "viewer frames/s (960x540)", "longest stall (ms)", "99th pct stall (ms)"])
    body += (f"\n\nMuJoCo's renderer in the studio's QOpenGLWidget on {window.view.gl_info}, window "
             f"{view_size[0]}x{view_size[1]} before the viewer was fixed at 960x540; a stall is the lateness of a "
             "5 ms QTimer. Goals: >= 60 frames/s, longest stall <= 50 ms with two workers. Frames/s with workers "
             f"is {busy[0] / max(idle[0], 1e-9):.2f}x the baseline. Load average when recorded: "
             f"{os.getloadavg()[0]:.1f} (other processes on the machine take CPU from software GL).")
    record("studio", "Studio responsiveness: viewer frame rate and event-loop stalls", body,
           'xvfb-run -a -s "-screen 0 1920x1080x24" python -m bench.bench_studio')
    return 0


if __name__ == "__main__":
    sys.exit(main())
