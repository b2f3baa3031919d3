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
measured in the same run, and two stall baselines: a separate bare Qt process repainting one label
window at 60 Hz (what any Qt window gets from this machine) and the studio doing nothing. Beside each
row, canaries: bare Python processes (no Qt, no GL, nice 0; one free, one pinned to each CPU) sleeping
5 ms at a time; the free one's lateness says how much of a stall the machine itself causes, and the
one on the GUI thread's CPU is taken out of each stall to give the studio's own share.
Run: xvfb-run -a -s "-screen 0 1920x1080x24" python -m bench.bench_studio  (--renderer: only the renderer
by setting, printed, nothing recorded; --why: where the worst stalls were spent)
"""
from __future__ import annotations

import copy
import os
import sys
import tempfile
import time

import numpy as np

from bench.report import record, table

SIZE = (960, 540)

# A process that only sleeps 5 ms at a time and prints (monotonic time, lateness ms) whenever a
# wake-up comes more than 2 ms late: the machine's own stalls, for comparison with the GUI's.
# With a CPU number as its argument it stays on that CPU: a virtual machine can stall one virtual
# CPU while the other runs, and a stall of the GUI thread is the machine's only if its own CPU stalled.
CANARY = """
import os, sys, time
if len(sys.argv) > 1:
    os.sched_setaffinity(0, {int(sys.argv[1])})
while True:
    t = time.monotonic()
    time.sleep(0.005)
    late = (time.monotonic() - t - 0.005) * 1000
    if late > 2:
        print(f"{time.monotonic():.4f} {late:.1f}", flush=True)
"""


class _CanaryProcess:
    def __init__(self, cpu: int | None) -> None:
        import subprocess

        self.log = tempfile.NamedTemporaryFile("w+", suffix=".canary", delete=False)
        self.proc = subprocess.Popen([sys.executable, "-c", CANARY] + ([str(cpu)] if cpu is not None else []),
                                     stdout=self.log)

    def records(self, t0: float, t1: float) -> list[tuple[float, float]]:
        self.log.flush()
        return [(float(a), float(b)) for a, b in (line.split() for line in open(self.log.name) if line.strip())
                if t0 <= float(a) <= t1 + 1.0]

    def stop(self) -> None:
        self.proc.kill()
        self.proc.wait()
        os.unlink(self.log.name)


class Canary:
    """One free canary process (its lateness is the table's canary column) and, where the CPUs can
    be named (Linux), one pinned to each CPU this process may run on."""

    def __init__(self) -> None:
        self.free = _CanaryProcess(None)
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        self.pinned = {cpu: _CanaryProcess(cpu) for cpu in cpus} if len(cpus) > 1 else {}

    def longest(self, t0: float, t1: float) -> float:
        """The free canary's longest lateness (ms) between monotonic times t0 and t1."""
        return max((late for end, late in self.free.records(t0, t1) if end <= t1), default=0.0)

    def late_intervals(self, t0: float, t1: float, cpu: int | None = None) -> list[tuple[float, float]]:
        """Monotonic (start, end) of each span in which a canary was not running when it should have:
        the one pinned to ``cpu``, else the free one."""
        c = self.pinned.get(cpu, self.free) if cpu is not None else self.free
        return [(end - late / 1000.0, end) for end, late in c.records(t0, t1)]

    def own_stalls(self, m: dict) -> list[float]:
        """For each stall of a measurement (``probe_stalls``), the ms of it the studio is to blame for:
        the stall less the time the canary on the GUI thread's CPU was stalled too (each log read once)."""
        by_cpu: dict = {}
        out = []
        for s0, s1, cpu in m["intervals"]:
            if cpu not in by_cpu:
                by_cpu[cpu] = self.late_intervals(*m["window"], cpu=cpu)
            out.append(own_stalls([(s0, s1)], by_cpu[cpu])[0])
        return out

    def stop(self) -> None:
        for c in (self.free, *self.pinned.values()):
            c.stop()


def current_cpu() -> int | None:
    """The CPU the calling thread last ran on (Linux: /proc/thread-self/stat), else None."""
    try:
        with open("/proc/thread-self/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[36])
    except (OSError, IndexError, ValueError):
        return None


def own_stalls(stalls: list[tuple[float, float]], machine: list[tuple[float, float]]) -> list[float]:
    """Each stall (monotonic start, end) less its overlap with spans in which the machine stalled a
    bare process too (the canary), in ms: the part of each stall the studio itself is to blame for."""
    out = []
    for s0, s1 in stalls:
        covered, cursor = 0.0, s0
        for m0, m1 in sorted(machine):
            a, b = max(m0, cursor), min(m1, s1)
            if b > a:
                covered += b - a
                cursor = b
        out.append(max(0.0, (s1 - s0) - covered) * 1000.0)
    return out


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


class StallSampler:
    """A watchdog thread that, while the GUI thread's heartbeat is late by more than ``after_ms``,
    samples the GUI thread's Python stack every few ms: where a stall was spent (``--why``).
    It needs the GIL to look, so a stall inside C code that holds the GIL is seen at its end.
    It also times the GUI thread's garbage collections (``gc.callbacks``)."""

    def __init__(self, after_ms: float = 25.0) -> None:
        import threading

        self.after = after_ms / 1000.0
        self.beat = time.monotonic()
        self.samples: list[tuple[float, tuple[str, ...]]] = []
        self.collections: list[tuple[float, float, int, int]] = []  # (start, end, generation, collected)
        self._gc_t0 = 0.0
        self._main = threading.main_thread().ident
        import gc

        gc.callbacks.append(self._on_gc)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stall-sampler", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import traceback

        while not self._stop.wait(0.004):
            now = time.monotonic()
            if now - self.beat > self.after:
                frame = sys._current_frames().get(self._main)
                if frame is not None:
                    stack = tuple(f"{os.path.relpath(fs.filename)}:{fs.lineno} {fs.name}"
                                  for fs in traceback.extract_stack(frame)[-6:])
                    self.samples.append((now, stack))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        import gc

        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._gc_t0 = time.monotonic()
        elif threading_main() and info.get("generation") is not None:
            t1 = time.monotonic()
            if t1 - self._gc_t0 > 0.005:
                self.collections.append((self._gc_t0, t1, int(info["generation"]), int(info.get("collected", 0))))

    def gc_in(self, t0: float, t1: float) -> list[tuple[float, int]]:
        """(ms, generation) of each garbage collection over 5 ms on the GUI thread between t0 and t1."""
        return [((b - a) * 1000.0, g) for a, b, g, _ in self.collections if b >= t0 and a <= t1]

    def where(self, t0: float, t1: float) -> list[tuple[str, ...]]:
        return [st for t, st in self.samples if t0 <= t <= t1]


def probe_stalls(app, seconds: float, sampler: StallSampler | None = None) -> dict:
    """Run the event loop for ``seconds`` with a 5 ms QTimer on it: its lateness is a stall (ms).
    ``intervals`` are the (monotonic start, end, CPU the GUI thread was last seen on) of each stall
    over 10 ms, for comparison with the canaries'."""
    from PySide6.QtCore import QTimer

    stalls: list[float] = []
    intervals: list[tuple[float, float, int | None]] = []
    last, cpu = [time.monotonic()], [current_cpu()]

    def tick():
        now = time.monotonic()
        late = max(0.0, (now - last[0]) * 1000.0 - 5.0)
        stalls.append(late)
        if late > 10.0 and len(stalls) > 5:
            intervals.append((now - late / 1000.0, now, cpu[0]))  # the CPU it was on when it stopped
        last[0] = now
        cpu[0] = current_cpu()
        if sampler is not None:
            sampler.beat = now

    probe = QTimer()
    probe.setInterval(5)
    probe.timeout.connect(tick)
    probe.start()
    m0, t0 = time.monotonic(), time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        app.processEvents()
        if sampler is not None:
            sampler.beat = time.monotonic()  # the loop came back: the GUI thread is alive
        time.sleep(0.0005)  # a real event loop sleeps when idle; this one must not spin the core
    dt = time.perf_counter() - t0
    probe.stop()
    s = sorted(stalls[5:]) or [0.0]
    return {"stall": s[-1], "p99": s[int(0.99 * (len(s) - 1))], "window": (m0, time.monotonic()),
            "intervals": intervals, "seconds": dt}


def measure(app, window, seconds: float, frames: bool = True, sampler: StallSampler | None = None) -> dict:
    """Frames painted per second, stalls (:func:`probe_stalls`) and the mean render scale over
    ``seconds`` of real time (``frames=False``: ask for no frames of its own, so the studio draws
    only what it asks for itself, and nothing at all when nothing plays: the stalls of a studio
    doing nothing)."""
    view = window.view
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
    if frames:
        view.request_frame()
    m = probe_stalls(app, seconds, sampler)
    view.frame_shown.disconnect(on_shown)
    view.frame_drawn.disconnect(on_drawn)
    return m | {"fps": shown[0] / m["seconds"], "scale": float(np.mean(scales)) if scales else 0.0,
                "render_ms": float(np.median(render_ms)) if render_ms else 0.0}


def _frame_costs(renderer, req, seconds: float) -> tuple[float, float]:
    """Median wall and CPU milliseconds per frame (render + read back). CPU is this process's time,
    the GL rasterizer threads included: it does not grow when other processes take the cores."""
    renderer.render(req)
    wall, cpu, t0 = [], [], time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        c0 = time.process_time()
        frame = renderer.render(req)
        cpu.append(1000.0 * (time.process_time() - c0))
        if frame.error:
            raise RuntimeError(frame.error)
        wall.append(frame.render_ms)
    return float(np.median(wall)), float(np.median(cpu))


def renderer_settings(model, seconds: float = 0.6, rounds: int = 3) -> list[tuple[str, float, float]]:
    """MuJoCo's renderer alone (no Qt) at SIZE for each setting the viewer can draw with, and at half
    size: (setting, median wall ms, median CPU ms). Rounds interleave the settings, so a burst of load
    from other processes falls on all of them."""
    import mujoco

    from viewers.frame_renderer import FrameRequest, SceneRenderer
    from viewers.offscreen import TRACK

    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    cam = TRACK.camera(data.subtree_com[1])
    bare_floor = copy.deepcopy(model)
    bare_floor.mat_texid[:] = -1  # the skybox is not a material's: it stays

    def req(m=model, w=SIZE[0], h=SIZE[1], **kw):
        return FrameRequest(0, m, m.qpos0.copy(), cam, mujoco.MjvOption(), w, h, **kw)

    samples = int(model.vis.quality.offsamples)
    cases = {  # name: (MuJoCo's own texture filtering?, request); "full": the model's own floor and sky
        "viewer default (lite floor and sky)": (False, req()),
        "viewer default, 480x270": (False, req(w=SIZE[0] // 2, h=SIZE[1] // 2)),
        "full floor and sky (the default before)": (False, req(lite=False)),
        "full, MuJoCo's texture filtering (the default before that)": (True, req(lite=False)),
        "full, untextured floor (not used; for scale)": (False, req(bare_floor, lite=False)),
        "full, shadows and reflections": (False, req(shadows=True, lite=False)),
        f"full, MSAA {samples}": (False, req(samples=samples, lite=False)),
        f"high quality: full, shadows, reflections, MSAA {samples}": (False, req(shadows=True, samples=samples,
                                                                              lite=False)),
    }
    wall: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(rounds):
        for mujoco_filtering in (False, True):  # one GL context at a time on this thread
            r = SceneRenderer(software_filtering=not mujoco_filtering)
            try:
                for name, (own, rq) in cases.items():
                    if own == mujoco_filtering:
                        w, c = _frame_costs(r, rq, seconds)
                        wall[name].append(w)
                        cpu[name].append(c)
            finally:
                r.close()
    return [(k, float(np.median(wall[k])), float(np.median(cpu[k]))) for k in cases]


def bare_qt_baseline(seconds: float = 10.0) -> dict:
    """The same stall probe in a separate, bare Qt process: one 1400x900 label window repainted
    every 16 ms (a playing view's rate), nothing else: what Qt alone gets from this machine."""
    import json
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-m", "bench.bench_studio", "--bare-qt", str(seconds)], cwd=root, env=env,
                         capture_output=True, text=True, timeout=seconds + 120)
    if out.returncode != 0:
        raise RuntimeError(f"the bare Qt baseline failed: {out.stderr[-500:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _bare_qt(seconds: float) -> int:
    """``--bare-qt SECONDS`` (internal): run the bare-window baseline and print its row as JSON."""
    import json

    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication, QLabel

    app = QApplication(sys.argv[:1])
    label = QLabel("bare")
    label.resize(1400, 900)
    label.show()
    frames = [0]

    def repaint():
        frames[0] += 1
        label.setText(f"frame {frames[0]}")

    timer = QTimer()
    timer.setInterval(16)
    timer.timeout.connect(repaint)
    timer.start()

    canary = Canary()
    try:
        time.sleep(0.5)
        m = probe_stalls(app, seconds)
        mine = canary.own_stalls(m)
        print(json.dumps({"stall": m["stall"], "p99": m["p99"], "canary": canary.longest(*m["window"]),
                          "own": max(mine, default=0.0), "fps": frames[0] / seconds}))
    finally:
        canary.stop()
    return 0


def settings_table(settings: list[tuple[str, float, float]]) -> str:
    return table([[name, f"{w:.1f}", f"{c:.1f}"] for name, w, c in settings],
                 ["renderer setting", "wall ms / frame", "CPU ms / frame"])


def main(why: bool = False) -> int:
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(sys.argv[:1])
    from app.studio import demo_checkpoint, load_default_clip, make_window
    from core.jobs.queue import JobSpec

    load_start = os.getloadavg()
    bare = bare_qt_baseline()  # first, before the studio's own threads exist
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
    settings = renderer_settings(window.model)
    demo = demo_checkpoint(window)
    view = window.view
    rows = []

    def run(label: str, seconds: float, policy: bool = False, paced: bool = False) -> None:
        if policy:
            if not demo or not window.play_checkpoint(demo):
                rows.append([label, "not measured: the demo checkpoint did not load"] + [""] * 7)
                return
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 1.0:  # the first steps warm torch up
                app.processEvents()
                time.sleep(0.001)
        # paced: only the frames the studio asks for itself (its 15 ms tick), the load a person makes
        modes = ((None, "adaptive, paced by the studio"),) if paced else ((None, "adaptive"), (1.0, "full size"))
        for scale, name in modes:
            view.set_render_scale(scale)
            m = measure(app, window, seconds, frames=not paced, sampler=sampler)
            rows.append([label, name, f"{m['fps']:.1f}", f"{m['scale'] * SIZE[0]:.0f}x{m['scale'] * SIZE[1]:.0f}",
                         f"{m['render_ms']:.1f}", f"{m['stall']:.0f}", f"{m['p99']:.0f}",
                         f"{canary.longest(*m['window']):.0f}", f"{own(m, f'{label}, {name}'):.0f}"])
        view.set_render_scale(None)
        if policy:
            window.stop_policy()
            load_default_clip(window)

    def own(m: dict, what: str) -> float:
        """The studio's own longest stall in a measurement; with --why, where the worst were spent."""
        mine = canary.own_stalls(m)
        if why:
            for (s0, s1, _), ms in sorted(zip(m["intervals"], mine), key=lambda p: -p[1])[:3]:
                if ms < 20:
                    break
                gcs = ", ".join(f"gen {g} {d:.0f} ms" for d, g in sampler.gc_in(s0, s1))
                print(f"[{what}] stall {1000 * (s1 - s0):.0f} ms, {ms:.0f} ms of it the studio's own"
                      + (f"; garbage collections in it: {gcs}" if gcs else "") + "; GUI thread:")
                seen: dict = {}
                for st in sampler.where(s0, s1 + 0.01):
                    seen[st] = seen.get(st, 0) + 1
                for st, n in sorted(seen.items(), key=lambda p: -p[1])[:2]:
                    print(f"  {n} sample(s):\n    " + "\n    ".join(st))
        return max(mine, default=0.0)

    canary = Canary()
    sampler = StallSampler() if why else None
    try:
        window.toggle_play()  # the clip paused: nothing moves, nothing is drawn
        idle = measure(app, window, 5.0, frames=False, sampler=sampler)
        rows.append(["baseline: a bare Qt label window repainted at 60 Hz (another process, no studio)", "none",
                     "0", "", "", f"{bare['stall']:.0f}", f"{bare['p99']:.0f}", f"{bare['canary']:.0f}",
                     f"{bare['own']:.0f}"])
        rows.append(["nothing playing (this machine's floor)", "none", "0", "", "", f"{idle['stall']:.0f}",
                     f"{idle['p99']:.0f}", f"{canary.longest(*idle['window']):.0f}",
                     f"{own(idle, 'nothing playing'):.0f}"])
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
        run(f"clip, two training workers ({running} running)", 10.0, paced=True)
        run(f"demo policy, two training workers ({running} running)", 10.0, policy=True, paced=True)
    finally:  # workers run in their own sessions: a failed measurement must not leave them training
        window.queue_panel.runner.shutdown(stop_workers=True)
        canary.stop()
        if sampler is not None:
            sampler.stop()
    gl = view.gl_info
    worker_nice = window.queue_panel.runner.by_kind["local"].nice
    window.close()
    load_end = os.getloadavg()
    body = table(rows, ["condition", "frames", "viewer frames/s (960x540)", "mean rendered size",
                        "render ms (median)", "longest stall (ms)", "99th pct stall (ms)",
                        "canary's longest (ms)", "studio's own longest (ms)"])
    bare = {name: (w, c) for name, w, c in settings}
    full, half = bare["viewer default (lite floor and sky)"], bare["viewer default, 480x270"]
    body += (f"\n\nCeiling, MuJoCo's renderer alone in the same run (render + read back, no Qt): "
             f"{full[0]:.1f} ms at 960x540 ({1000 / full[0]:.0f} frames/s), {half[0]:.1f} ms at 480x270 "
             f"({1000 / half[0]:.0f} frames/s), on {gl}. The viewer renders on its own thread and the GUI "
             "thread only paints finished images; a stall is the lateness of a 5 ms QTimer. Goals: >= 60 "
             "frames/s, longest stall <= 50 ms with two workers. The first row is the baseline measured in the same "
             "run: the same probe in a separate bare Qt process whose one window (a label) is repainted every 16 ms, "
             "no studio, no GL, no torch: the stalls any Qt window gets from this machine. Rows not marked paced ask for each frame as soon as "
             "the one before arrives (the renderer's capacity, and a stress test: the rasterizer keeps both cores "
             "busy); paced rows draw only what the studio asks for, as when a person uses it. "
             "\"adaptive\" renders smaller while the picture "
             "moves (a 60 frames/s budget, at least half size) and scales the image up; a policy row shows "
             "what the policy's 30 Hz steps and the renderer give together. Training workers run at nice "
             f"{worker_nice} (core.jobs.worker), below the studio. Load average (1 min) "
             f"{load_start[0]:.1f} at the start, {load_end[0]:.1f} at the end: other processes on the machine "
             "take CPU from software GL, and the virtual machine itself sometimes is not scheduled (see the "
             "\"nothing playing\" row), so numbers vary from run to run. The canary is a bare Python process "
             "(no Qt, no GL, nice 0) that sleeps 5 ms at a time; its longest lateness in the same seconds is the "
             "stall the machine gives any process, whatever the studio does. The studio's own longest stall is each "
             "stall less the time in it during which a canary pinned to the CPU the GUI thread was on was not "
             "running either (bench.bench_studio.own_stalls; the virtual machine sometimes stalls one of its CPUs "
             "alone): the part no process on that CPU would have escaped is taken out, what is left the studio "
             "caused. "
             "The studio freezes its long-lived "
             "objects out of the garbage collector's full walks (app/heap.py: ~360k objects, 100-280 ms a walk)."
             "\n\n"
             "MuJoCo's renderer alone by setting (960x540 unless named; median of interleaved rounds). CPU ms is "
             "this process's CPU time per frame, rasterizer threads included: what a frame costs whatever else "
             "runs; wall ms falls below it when a second core is free. The floor does not reflect (reflectance "
             "0), so reflections cost nothing in this scene. On software GL the viewer draws a cheaper copy of the "
             "scene (viewers/lite_scene.py: a finite floor with a 2x2 checker in fog, a painted sky; the model's "
             "infinite floor is 40,000 lit quads, its skybox and 512x512 checker are sampled at every pixel); "
             "View > High-quality rendering draws the full scene, whose textures are still sampled more cheaply "
             "there (viewers.frame_renderer.SceneRenderer._filter_textures).\n\n")
    body += settings_table(settings)
    record("studio", "Studio responsiveness: viewer frame rate and event-loop stalls", body,
           'xvfb-run -a -s "-screen 0 1920x1080x24" python -m bench.bench_studio')
    return 0


def print_renderer_settings() -> int:
    """``--renderer``: only the renderer-by-setting table, printed (nothing recorded)."""
    from viewers.offscreen import scene_model

    print(f"load average {os.getloadavg()[0]:.1f}")
    print(settings_table(renderer_settings(scene_model())))
    return 0


def cli(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m bench.bench_studio", description=__doc__.split("\n\n")[0])
    ap.add_argument("--renderer", action="store_true", help="only the renderer-by-setting table, printed")
    ap.add_argument("--bare-qt", type=float, metavar="SECONDS", help=argparse.SUPPRESS)
    ap.add_argument("--why", action="store_true",
                    help="sample the GUI thread's stack during stalls and print where the worst were spent")
    args = ap.parse_args(argv)
    if args.bare_qt:
        return _bare_qt(args.bare_qt)
    return print_renderer_settings() if args.renderer else main(why=args.why)


if __name__ == "__main__":
    sys.exit(cli())
