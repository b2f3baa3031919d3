"""The studio stays responsive while it plays: MuJoCo renders on the viewer's own thread, a policy
steps (env, SMP reward, heat) on another, and the GUI thread only shows finished frames and samples.

The GL tests play the embedded demo (a real prior and policy) in a 960x540 viewer, with the ghost
and heat colouring on, and check where the work ran, that frames and steps keep coming, and how
late a 5 ms timer on the GUI thread was. Before this design the GUI thread rendered each frame
itself (193-343 ms stalls measured at 960x540 on this 2-core machine under load).
"""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from studio_helpers import rest_motion, shown_view, studio, tiny_prior, tiny_run  # noqa: F401

STALL_P99_MS = 100.0  # loose for a loaded CI machine: 5-40 ms measured here, 180-280 ms before


# --- no GL --------------------------------------------------------------------------------------

def test_render_scale_fits_the_budget_and_stays_full_when_fast():
    from viewers.render_scale import STEP, RenderScale

    r = RenderScale(budget_ms=16.0, min_scale=0.5)
    assert r.scale() == 1.0  # nothing measured yet
    r.observe(1.0, 10.0)
    assert r.scale() == 1.0  # a full frame within the budget
    r = RenderScale(budget_ms=16.0, min_scale=0.5, smoothing=1.0)
    r.observe(1.0, 32.0)  # twice the budget: half the pixels, 1/sqrt(2) of the size, rounded down
    s = r.scale()
    assert s == pytest.approx(np.floor((0.5 ** 0.5) / STEP) * STEP) and s * s * 32.0 <= 16.0
    r.observe(0.5, 40.0)  # 160 ms a full frame: clamped at half size
    assert r.scale() == 0.5
    with pytest.raises(ValueError, match="min_scale"):
        RenderScale(min_scale=0.0)


def test_stream_plot_pages_its_x_window_and_keeps_its_y_range(qtbot):
    from viewers.plots import StreamPlot

    p = StreamPlot("t", capacity=100, redraw_ms=0)
    qtbot.addWidget(p)
    for i in range(1, 101):
        p.append(step=i, a=np.sin(i / 5.0))
    (x0, x1), (y0, y1) = p.getPlotItem().viewRange()
    assert (x0, x1) == pytest.approx((1, 101))
    assert y0 < -0.99 and y1 > 0.99
    p.append(step=101, a=0.5)
    assert p.getPlotItem().viewRange()[0] == pytest.approx((1, 101))  # still inside: no move
    p.append(step=102, a=0.5)  # past the right end: the window jumps by half its width
    assert p.getPlotItem().viewRange()[0] == pytest.approx((52, 152))
    assert p.getPlotItem().viewRange()[1] == pytest.approx((y0, y1))  # samples inside the range: unchanged
    p.append(step=103, a=5.0)  # a sample above it: the range grows to show it
    assert p.getPlotItem().viewRange()[1][1] > 5.0


def test_stream_plot_labels_small_values_as_they_are(qtbot):
    """Rewards of ~1e-3 are labelled in their own units, not rescaled under a "(x0.001)" axis title."""
    from viewers.plots import StreamPlot

    p = StreamPlot("t", capacity=50, y_label="reward", redraw_ms=0)
    qtbot.addWidget(p)
    for i in range(50):
        p.append(step=i, r=1e-3 * (1 + np.sin(i / 4.0)))
    left = p.getPlotItem().getAxis("left")
    assert left.autoSIPrefixScale == 1.0 and "x0.001" not in left.labelString()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("stepper_run")
    return tiny_run(root, tiny_prior(root))


def test_policy_stepper_runs_steps_off_the_calling_thread(run):
    from app.policy_player import PolicyPlayer
    from app.policy_stepper import PolicyStepper

    player = PolicyPlayer(run / "checkpoints" / "iter_000002.safetensors")
    ran_on = []
    compute = player.compute_step

    def recording_compute():
        ran_on.append(threading.get_ident())
        return compute()

    player.compute_step = recording_compute  # the real step, noting which thread ran it
    passes = [0]
    eps = player.reward.eps_fn

    def counted_eps(x_t, t):
        passes[0] += 1
        return eps(x_t, t)

    player.reward.eps_fn = counted_eps
    stepper = PolicyStepper(player)
    try:
        assert stepper.poll() is None and not stepper.busy  # nothing asked for yet
        assert stepper.request() and not stepper.request()  # one step in flight at a time
        s1 = stepper.finish()
        assert s1.step == 1 and player.steps == 1
        np.testing.assert_array_equal(s1.qpos, player.qpos())  # the env is in the state handed out
        assert stepper.finish() is None  # nothing in flight any more
        stepper.request()
        deadline = time.monotonic() + 30
        s2 = None
        while s2 is None and time.monotonic() < deadline:
            s2 = stepper.poll()
            time.sleep(0.001)
        assert s2 is not None and s2.step == 2 and player.steps == 2
        assert stepper.step_now().step == 3
        assert ran_on and threading.get_ident() not in ran_on
        assert s1.losses is not None and s1.body_heat is not None  # reward and heat were computed there
        assert passes[0] == player._computed == 3  # one denoiser pass a step gives both
        if sys.platform.startswith("linux"):  # the stepping thread yields to the one that shows the steps
            from core.thread_priority import HELPER_THREAD_NICE, thread_nice

            assert thread_nice(stepper.native_id) == min(19, thread_nice() + HELPER_THREAD_NICE)
    finally:
        stepper.stop()
        player.close()


def test_a_stall_is_blamed_on_the_studio_only_for_the_time_a_bare_process_ran():
    from bench.bench_studio import own_stalls

    machine = [(1.00, 1.03), (1.02, 1.05), (2.0, 2.1)]  # overlapping spans count once
    stalls = [(0.99, 1.06), (1.5, 1.56), (2.02, 2.08), (3.0, 3.0)]
    np.testing.assert_allclose(own_stalls(stalls, machine), [20.0, 60.0, 0.0, 0.0], atol=1e-9)
    assert own_stalls(stalls, []) == pytest.approx([70.0, 60.0, 60.0, 0.0])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice values are Linux's")
def test_the_render_thread_and_its_rasterizer_threads_run_below_the_caller():
    import mujoco

    from core.thread_priority import HELPER_THREAD_NICE, thread_nice
    from viewers.frame_renderer import FrameRequest
    from viewers.offscreen import TRACK, scene_model
    from viewers.render_thread import RenderThread

    def tasks() -> dict[int, str]:
        return {int(t.name): (t / "comm").read_text().strip() for t in Path("/proc/self/task").iterdir()}

    before = set(tasks())
    m = scene_model()
    rt = RenderThread(lambda frame: None)
    try:
        req = FrameRequest(0, m, m.qpos0.copy(), TRACK.camera(np.zeros(3)), mujoco.MjvOption(), 160, 90)
        frame = rt.render_now(req)
        assert frame.pixels is not None, frame.error
        lowered = min(19, thread_nice() + HELPER_THREAD_NICE)
        assert thread_nice(rt.native_id) == lowered
        made = {tid: name for tid, name in tasks().items() if tid not in before}
        assert rt.native_id in made, made
        # Every thread the renderer made runs lowered: the rasterizer's workers, when its context is the
        # process's first (Mesa makes them once), and Mesa's shader-cache thread (which it puts at 19 itself).
        assert {name: thread_nice(tid) >= lowered for tid, name in made.items()} == {n: True for n in made.values()}
    finally:
        rt.stop()


# --- GL -----------------------------------------------------------------------------------------

@pytest.mark.gl
def test_reduced_frames_while_moving_then_a_full_size_frame_when_still(qtbot):
    from viewers.offscreen import scene_model

    model = scene_model()
    v = shown_view(qtbot, model, size=(480, 270))
    v.set_render_scale(0.5)
    q = model.qpos0.copy()
    sizes = set()
    for i in range(40):
        q[0] = 0.01 * i
        v.set_state(q)
        qtbot.wait(10)
        sizes.add(round(v.render_scale(), 2))
    assert 0.5 in sizes, f"no reduced frame while the pose changed every 10 ms (scales {sizes})"
    qtbot.waitUntil(lambda: v.render_scale() == 1.0, timeout=5000)  # held still: redrawn full size
    assert v.grab_rgb().shape == (270, 480, 3)


@pytest.mark.gl
def test_gui_thread_stays_responsive_while_a_policy_plays(qtbot, studio, monkeypatch):
    from PySide6.QtCore import QElapsedTimer, QTimer

    from app.ghost import clip_track
    from app.policy_player import PolicyPlayer
    from app.studio import demo_checkpoint
    from viewers.frame_renderer import SceneRenderer

    gui = threading.get_ident()
    threads = {"render": set(), "step": set()}
    render, compute = SceneRenderer.render, PolicyPlayer.compute_step

    def noted_render(self, req):
        threads["render"].add(threading.get_ident())
        return render(self, req)

    def noted_compute(self):
        threads["step"].add(threading.get_ident())
        return compute(self)

    monkeypatch.setattr(SceneRenderer, "render", noted_render)  # the real methods, noting their thread
    monkeypatch.setattr(PolicyPlayer, "compute_step", noted_compute)

    w = studio
    w.resize(1400, 900)
    with qtbot.waitExposed(w):
        w.show()
    w.view.setFixedSize(960, 540)
    demo = demo_checkpoint(w)
    assert demo is not None and w.play_checkpoint(demo), w.last_error
    assert w.heat_action.isChecked()
    w.ghost.set_track(clip_track(rest_motion(frames=31, step=0.02), w.spec, w.model.nq))
    qtbot.waitUntil(lambda: w.policy.steps >= 5, timeout=30000)  # torch and the renderer warmed up

    gaps: list[float] = []
    clock = QElapsedTimer()
    clock.start()
    last = [clock.nsecsElapsed()]

    def tick():
        now = clock.nsecsElapsed()
        gaps.append((now - last[0]) / 1e6 - 5.0)
        last[0] = now

    shown = [0]
    w.view.frame_shown.connect(lambda: shown.__setitem__(0, shown[0] + 1))
    probe = QTimer()
    probe.setInterval(5)
    probe.timeout.connect(tick)
    steps0 = w.policy.steps
    probe.start()
    qtbot.wait(4000)
    probe.stop()

    assert threads["render"] and gui not in threads["render"], "MuJoCo rendered on the GUI thread"
    assert threads["step"] and gui not in threads["step"], "the policy stepped on the GUI thread"
    assert w.policy.steps - steps0 >= 20, f"only {w.policy.steps - steps0} policy steps in 4 s"
    assert shown[0] >= 20, f"only {shown[0]} new frames painted in 4 s"
    assert w.view.ghost_backend == "moderngl" and w.view.ghost_qpos() is not None
    # The 99th percentile, not the maximum: on a loaded 2-core machine the OS sometimes leaves any
    # thread unscheduled for 100-300 ms (the GUI thread of an idle Qt loop too); a GUI thread that
    # renders or steps itself is late on every frame (p99 180-280 ms measured here before).
    late = sorted(gaps[3:])
    p99 = late[int(0.99 * (len(late) - 1))]
    assert p99 < STALL_P99_MS, f"the GUI thread was {p99:.0f} ms late at the 99th percentile (longest {late[-1]:.0f})"
    assert late[-1] < 1000.0, f"the GUI thread froze for {late[-1]:.0f} ms"

    # Paused, the env holds the state on screen and the view settles on a full-size frame of it.
    w.toggle_play()
    s = w._policy_sample
    np.testing.assert_array_equal(w.policy.qpos(), s.qpos)
    assert w.policy.steps == s.step
    qtbot.waitUntil(lambda: w.view.render_scale() == 1.0, timeout=5000)
    img = w.view.grab_rgb()
    assert img.shape == (540, 960, 3) and float(img.std()) > 15.0


class _GapProbe:
    """How late a 5 ms QTimer on the GUI thread fires (ms past its interval), while it runs."""

    def __init__(self) -> None:
        from PySide6.QtCore import QElapsedTimer, QTimer

        self.gaps: list[float] = []
        self._clock = QElapsedTimer()
        self._timer = QTimer()
        self._timer.setInterval(5)
        self._timer.timeout.connect(self._tick)

    def _tick(self) -> None:
        now = self._clock.nsecsElapsed()
        self.gaps.append((now - self._last) / 1e6 - 5.0)
        self._last = now

    def __enter__(self) -> "_GapProbe":
        self._clock.start()
        self._last = self._clock.nsecsElapsed()
        self._timer.start()
        return self

    def __exit__(self, *exc) -> None:
        self._timer.stop()

    def longest(self) -> float:
        return max(self.gaps[1:], default=0.0)


def _shown_with_demo(qtbot, w) -> str:
    """Show the studio ``w``; the embedded demo checkpoint's path."""
    from app.studio import demo_checkpoint

    with qtbot.waitExposed(w):
        w.show()
    demo = demo_checkpoint(w)
    assert demo is not None
    return demo


@pytest.mark.gl
def test_a_clicked_checkpoint_loads_off_the_gui_thread(qtbot, studio, monkeypatch, tmp_path):
    """Loading builds the env, the reward's prior and the first start state (seconds on a busy
    machine); a click starts it in the background and the GUI thread keeps running meanwhile."""
    from app.policy_player import PolicyPlayer

    gui = threading.get_ident()
    loaded_on = []
    init = PolicyPlayer.__init__

    def slow_init(self, *a, **kw):
        loaded_on.append(threading.get_ident())
        time.sleep(1.0)  # a load as slow as the demo's first one here
        init(self, *a, **kw)

    monkeypatch.setattr(PolicyPlayer, "__init__", slow_init)
    w = studio
    demo = _shown_with_demo(qtbot, w)
    with _GapProbe() as probe:
        w.checkpoints.play_requested.emit(demo)  # what a double click or Play does
        assert w.policy is None and w.loader.busy and "Loading" in w.statusBar().currentMessage()
        assert not w.load_checkpoint(demo), "a second load while one runs is refused"
        qtbot.waitUntil(lambda: w.policy is not None, timeout=30000)
    assert loaded_on and gui not in loaded_on, "the checkpoint was loaded on the GUI thread"
    assert probe.longest() < 800.0, f"the GUI thread was {probe.longest():.0f} ms late while loading"
    qtbot.waitUntil(lambda: w.policy.steps >= 3, timeout=30000)

    bad = tmp_path / "iter_000001.safetensors"
    bad.write_bytes(b"not a checkpoint")
    w.checkpoints.play_requested.emit(str(bad))
    qtbot.waitUntil(lambda: "Cannot play iter_000001.safetensors" in w.last_error, timeout=30000)
    assert w.policy is not None, "the policy playing before keeps playing"
    from studio_helpers import dismiss_messages

    dismiss_messages(w)


@pytest.mark.gl
def test_compared_policies_step_off_the_gui_thread_in_lockstep(qtbot, studio, monkeypatch):
    from app.policy_player import PolicyPlayer
    from app.studio import demo_checkpoint

    gui = threading.get_ident()
    stepped_on = set()
    compute = PolicyPlayer.compute_step

    def slow_compute(self):
        stepped_on.add(threading.get_ident())
        time.sleep(0.08)  # two steps like this per tick on the GUI thread were a 160 ms stall
        return compute(self)

    monkeypatch.setattr(PolicyPlayer, "compute_step", slow_compute)
    w = studio
    with qtbot.waitExposed(w):
        w.show()
    demo = demo_checkpoint(w)
    assert w.compare_checkpoints(demo, demo), w.last_error
    cw = w.compare_window
    qtbot.waitExposed(cw)
    a, b = cw.players
    qtbot.waitUntil(lambda: a.steps >= 2, timeout=30000)
    with _GapProbe() as probe:
        qtbot.wait(2500)
    cw.toggle_play()
    assert a.steps == b.steps >= 10, (a.steps, b.steps)
    assert stepped_on and gui not in stepped_on, "the compared policies stepped on the GUI thread"
    late = sorted(probe.gaps[3:])
    assert late[int(0.99 * (len(late) - 1))] < STALL_P99_MS, f"GUI thread late: {late[-10:]}"
    cw.step()
    assert a.steps == b.steps and not cw.playing
    cw.close()


@pytest.mark.gl
def test_a_clip_chosen_while_a_checkpoint_loads_is_not_replaced_by_it(qtbot, studio, monkeypatch):
    """The user's last choice wins: a clip played while a clicked checkpoint still loads keeps
    playing when the load finishes (the checkpoint's player is closed, not played)."""
    from app.policy_player import PolicyPlayer

    gate = threading.Event()
    made = []
    init, close = PolicyPlayer.__init__, PolicyPlayer.close

    def held_init(self, *a, **kw):
        gate.wait(30)
        init(self, *a, **kw)
        made.append(self)

    closed = []

    def noted_close(self):
        closed.append(self)
        close(self)

    monkeypatch.setattr(PolicyPlayer, "__init__", held_init)
    monkeypatch.setattr(PolicyPlayer, "close", noted_close)
    w = studio
    demo = _shown_with_demo(qtbot, w)
    w.checkpoints.play_requested.emit(demo)
    assert w.loader.busy
    w.play_motion(rest_motion(frames=31, name="chosen later"))
    gate.set()
    qtbot.waitUntil(lambda: not w.loader.busy, timeout=60000)
    qtbot.wait(50)
    assert w.policy is None, "the checkpoint loaded in the background replaced the clip chosen after it"
    assert w.player.motion.name == "chosen later" and w.player.playing
    assert made and made[0] in closed, "the unused player was not closed"
    # A later click plays as usual.
    assert w.load_checkpoint(demo)
    qtbot.waitUntil(lambda: w.policy is not None, timeout=60000)
