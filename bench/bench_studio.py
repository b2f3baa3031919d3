"""Studio responsiveness: viewer frames/s at 960x540 and the longest event-loop stall while
two training workers run. Needs a display (run under xvfb-run).

The viewer renders on its own thread (viewers/render_thread.py) and a policy steps on another
(app/policy_stepper.py); this measures what a person sees: new frames painted per second in a
960x540 viewer (each frame is asked for as soon as the one before arrives, so the renderer is
never idle) and the lateness of a 5 ms QTimer on the GUI thread (a stall; goal <= 50 ms). Rows:
the default adaptive resolution (frames rendered smaller while the picture moves, scaled up, a
full-size frame when it stops) and frames always at full size; a clip playing, and the embedded
demo policy playing (env, SMP reward, heat and live plots); with no workers and with two. The
ceiling: MuJoCo's renderer alone (render and read back, no Qt, no other work) at the same sizes,
measured in the same run, and the stalls of the studio doing nothing (on this virtual machine even an
idle Qt event loop is sometimes not scheduled for 50-200 ms, so that row is the floor of the stall column).
Run: xvfb-run -a -s "-screen 0 1920x1080x24" python -m bench.bench_studio
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np

from bench.report import record, table

SIZE = (960, 540)


def measure(app, window, seconds: float, frames: bool = True) -> dict:
    """Frames painted per second, stalls (ms) and the mean render scale over ``seconds`` of real time
    (``frames=False``: ask for no frames, to see the stalls of a studio doing nothing)."""
    from PySide6.QtCore import QElapsedTimer, QTimer

    view = window.view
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
    shown, scales, render_ms = [0], [], []

    def on_shown():
        shown[0] += 1
        scales.append(view.render_scale())

    def on_drawn(ms: float):
        render_ms.append(ms)
        if frames:
            view.request_frame()  # keep the render thread busy: frames as fast as it delivers them

    view.frame_shown.connect(on_shown)
    view.frame_drawn.connect(on_drawn)
    probe.start()
    if frames:
        view.request_frame()
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        app.processEvents()
        time.sleep(0.0005)  # a real event loop sleeps when idle; this one must not spin the core
    dt = time.perf_counter() - t0
    probe.stop()
    view.frame_shown.disconnect(on_shown)
    view.frame_drawn.disconnect(on_drawn)
    s = sorted(stalls[5:]) or [0.0]
    return {"fps": shown[0] / dt, "stall": s[-1], "p99": s[int(0.99 * (len(s) - 1))],
            "scale": float(np.mean(scales)) if scales else 0.0,
            "render_ms": float(np.median(render_ms)) if render_ms else 0.0}


def ceiling(model, seconds: float = 2.0) -> dict[float, float]:
    """Median milliseconds of MuJoCo's renderer alone (render + read back) per linear scale of SIZE."""
    import mujoco

    from viewers.frame_renderer import FrameRequest, SceneRenderer
    from viewers.offscreen import TRACK

    r = SceneRenderer()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    cam = TRACK.camera(data.subtree_com[1])
    out = {}
    try:
        for scale in (1.0, 0.5):
            w, h = int(SIZE[0] * scale), int(SIZE[1] * scale)
            req = FrameRequest(0, model, model.qpos0.copy(), cam, mujoco.MjvOption(), w, h)
            if r.render(req).error:
                raise RuntimeError(r.render(req).error)
            times, t0 = [], time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                times.append(r.render(req).render_ms)
            out[scale] = float(np.median(times))
    finally:
        r.close()
    return out


def main() -> int:
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(sys.argv[:1])
    from app.studio import demo_checkpoint, load_default_clip, make_window
    from core.jobs.queue import JobSpec

    load_start = os.getloadavg()
    root = tempfile.mkdtemp(prefix="smp-bench-studio-")
    window = make_window(root=root, max_concurrent=2)
    window.resize(1400, 900)
    window.show()
    load_default_clip(window)
    for _ in range(50):
        app.processEvents()
        time.sleep(0.01)
    window.view.setFixedSize(*SIZE)
    for _ in range(20):
        app.processEvents()
    bare = ceiling(window.model)
    demo = demo_checkpoint(window)
    view = window.view
    rows = []

    def run(label: str, seconds: float, policy: bool = False) -> None:
        if policy:
            if not demo or not window.play_checkpoint(demo):
                rows.append([label, "not measured: the demo checkpoint did not load"] + [""] * 5)
                return
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 1.0:  # the first steps warm torch up
                app.processEvents()
                time.sleep(0.001)
        for scale, name in ((None, "adaptive"), (1.0, "full size")):
            view.set_render_scale(scale)
            m = measure(app, window, seconds)
            rows.append([label, name, f"{m['fps']:.1f}", f"{m['scale'] * SIZE[0]:.0f}x{m['scale'] * SIZE[1]:.0f}",
                         f"{m['render_ms']:.1f}", f"{m['stall']:.0f}", f"{m['p99']:.0f}"])
        view.set_render_scale(None)
        if policy:
            window.stop_policy()
            load_default_clip(window)

    try:
        window.toggle_play()  # the clip paused: nothing moves, nothing is drawn
        idle = measure(app, window, 5.0, frames=False)
        rows.append(["nothing playing (this machine's floor)", "none", "0", "", "", f"{idle['stall']:.0f}",
                     f"{idle['p99']:.0f}"])
        window.toggle_play()
        run("clip, no workers", 5.0)
        run("demo policy, no workers", 5.0, policy=True)
        for seed in (0, 1):
            window.queue_panel.queue.add(JobSpec(task="target_speed", w_prior=0.0, w_task=1.0, num_envs=16,
                                                 iterations=400, seed=seed))
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 8.0:  # let both workers start and train
            app.processEvents()  # the queue panel's timer polls the runner
            time.sleep(0.001)
        running = sum(j.status == "running" for j in window.queue_panel.queue.jobs)
        run(f"clip, two training workers ({running} running)", 6.0)
        run(f"demo policy, two training workers ({running} running)", 6.0, policy=True)
    finally:  # workers run in their own sessions: a failed measurement must not leave them training
        window.queue_panel.runner.shutdown(stop_workers=True)
    gl = view.gl_info
    window.close()
    load_end = os.getloadavg()
    body = table(rows, ["condition", "frames", "viewer frames/s (960x540)", "mean rendered size",
                        "render ms (median)", "longest stall (ms)", "99th pct stall (ms)"])
    body += (f"\n\nCeiling, MuJoCo's renderer alone in the same run (render + read back, no Qt): "
             f"{bare[1.0]:.1f} ms at 960x540 ({1000 / bare[1.0]:.0f} frames/s), {bare[0.5]:.1f} ms at 480x270 "
             f"({1000 / bare[0.5]:.0f} frames/s), on {gl}. The viewer renders on its own thread and the GUI "
             "thread only paints finished images; a stall is the lateness of a 5 ms QTimer. Goals: >= 60 "
             "frames/s, longest stall <= 50 ms with two workers. \"adaptive\" renders smaller while the picture "
             "moves (a 60 frames/s budget, at least half size) and scales the image up; a policy row shows "
             "what the policy's 30 Hz steps and the renderer give together. Load average (1 min) "
             f"{load_start[0]:.1f} at the start, {load_end[0]:.1f} at the end: other processes on the machine "
             "take CPU from software GL, and the virtual machine itself sometimes is not scheduled (see the "
             "\"nothing playing\" row), so numbers vary from run to run.")
    record("studio", "Studio responsiveness: viewer frame rate and event-loop stalls", body,
           'xvfb-run -a -s "-screen 0 1920x1080x24" python -m bench.bench_studio')
    return 0


if __name__ == "__main__":
    sys.exit(main())
