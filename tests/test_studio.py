"""The studio window (needs an X display for the GL viewer): docks, menus, playback, layout
persistence, motion errors, and a trained checkpoint played with live reward plots."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from PySide6.QtCore import QSettings, Qt
from PySide6.QtWidgets import QMessageBox

pytestmark = pytest.mark.gl


@pytest.fixture
def settings_path(tmp_path):
    return tmp_path / "studio.ini"


@pytest.fixture
def make(qtbot, tmp_path, settings_path):
    from app.studio import make_window, studio_settings

    windows = []

    def _make():
        w = make_window(studio_settings(settings_path), tmp_path / "runs")
        qtbot.addWidget(w)
        windows.append(w)
        return w

    yield _make
    for w in windows:
        w.close()


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A real (tiny) SMP training run: random-weight prior with two styles, 2 envs, 2 iterations."""
    from studio_helpers import tiny_prior, tiny_run

    root = tmp_path_factory.mktemp("studio_run")
    prior = tiny_prior(root)
    return tiny_run(root, prior), prior


def test_window_plays_walk_with_docks_menus_and_keys(qtbot, make):
    from app.studio import load_default_clip

    w = make()
    assert set(w.docks) == {"Motions", "Checkpoints", "Prior editor", "Plots", "Training queue"}
    menus = [a.text() for a in w.menuBar().actions()]
    assert menus == ["&File", "&Playback", "&View", "&Help"]
    view_menu = w.menuBar().actions()[2].menu()
    assert [a.text() for a in view_menu.actions() if a.text()][:5] == list(w.docks)
    assert w.centralWidget() is w.view
    assert load_default_clip(w) and w.player.motion is not None
    w.show()
    qtbot.waitExposed(w)
    t0 = w.player.time
    qtbot.waitUntil(lambda: w.player.time > t0 + 0.2, timeout=5000)
    qtbot.waitUntil(lambda: w.view.frames_per_second() > 0, timeout=5000)
    assert "walk" in w.time_label.text()
    w.activateWindow()
    qtbot.waitUntil(w.isActiveWindow, timeout=5000)
    qtbot.keyClick(w.view, Qt.Key.Key_Space)
    assert not w.player.playing
    t = w.player.time
    qtbot.keyClick(w.view, Qt.Key.Key_Right)
    assert w.player.time == pytest.approx(t + w.player.frame_dt)
    qtbot.keyClick(w.view, Qt.Key.Key_S)
    assert w.player.slow
    qtbot.keyClick(w.view, Qt.Key.Key_T)
    assert not w.view.is_tracking() and not w.track_action.isChecked()


def test_layout_persists_and_resets(qtbot, make, settings_path):
    w = make()
    w.show()
    qtbot.waitExposed(w)
    w.docks["Prior editor"].toggleViewAction().trigger()
    assert not w.docks["Prior editor"].isVisible()
    w.close()
    assert QSettings(str(settings_path), QSettings.Format.IniFormat).value("window/state") is not None
    w2 = make()
    w2.show()
    qtbot.waitExposed(w2)
    assert not w2.docks["Prior editor"].isVisible()
    w2.reset_layout_action.trigger()
    assert all(d.isVisible() for d in w2.docks.values() if not w2.tabifiedDockWidgets(d)) \
        and w2.docks["Prior editor"].isVisible()


def test_high_quality_rendering_is_a_remembered_view_choice(qtbot, make):
    w = make()
    w.show()
    qtbot.waitExposed(w)
    qtbot.waitUntil(lambda: bool(w.view.gl_info), timeout=10000)
    software = w.view.is_software_gl()
    assert not w.quality_action.isChecked()
    assert w.view.shadows_enabled() == (not software)
    assert w.view.lite_scene_enabled() == software  # viewers.lite_scene's floor and sky
    plain = w.view.grab_rgb()
    w.quality_action.trigger()
    assert w.view.shadows_enabled() and w.view.msaa_samples() == int(w.model.vis.quality.offsamples) > 0
    assert not w.view.lite_scene_enabled() and w.view.snapshot().lite is False  # the model's own floor and sky
    shaded = w.view.grab_rgb()
    assert shaded.shape == plain.shape
    if software:  # a GPU draws shadows either way; on software GL this choice adds them
        assert np.abs(shaded.astype(int) - plain.astype(int)).mean() > 0.5
    w.close()
    w2 = make()
    w2.show()
    qtbot.waitUntil(lambda: bool(w2.view.gl_info), timeout=10000)
    assert w2.quality_action.isChecked() and w2.view.shadows_enabled()
    assert not w2.view.lite_scene_enabled()
    w2.quality_action.trigger()
    assert w2.view.shadows_enabled() == (not software)
    assert w2.view.msaa_samples() == (0 if software else int(w2.model.vis.quality.offsamples))
    assert w2.view.lite_scene_enabled() == software


def test_bad_bvh_shows_the_reason_and_the_studio_goes_on(qtbot, make, tmp_path):
    from app.main_window import STATUS_CHARS
    from app.studio import load_default_clip

    w = make()
    load_default_clip(w)
    w.show()
    qtbot.waitExposed(w)
    walk = w.player.motion
    bad = tmp_path / "odd.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                   " End Site\n {\n OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.033\n0 0 0\n")
    assert w.motions.import_file(bad) is False
    assert "odd.bvh" in w.last_error and "retarget map" in w.last_error
    assert w.player.motion is walk
    assert len(w.statusBar().currentMessage()) <= STATUS_CHARS  # cut short beside the time label...
    w.show_error("x" * 500)
    assert w.statusBar().currentMessage().endswith("…") and len(w.last_error) == 500  # ...whole in the box
    t0 = w.player.time
    qtbot.waitUntil(lambda: w.player.time > t0, timeout=5000)  # still playing
    for box in w.findChildren(QMessageBox):
        box.close()


def test_checkpoint_browser_plays_a_policy_with_live_rewards(qtbot, make, tiny_run):
    run, _ = tiny_run
    w = make()
    w.checkpoints.set_root(run.parent)
    items = w.checkpoints.checkpoint_items()
    labels = [i.text(0) for i in items]
    assert "iter 2" in labels and "iter 1" in labels
    tops = [w.checkpoints.tree.topLevelItem(i) for i in range(w.checkpoints.tree.topLevelItemCount())]
    top = next(t for t in tops if not t.text(0).startswith("demo/"))  # the embedded demo is listed first
    assert top.text(1) == "finished" and top.text(2) == "2"
    w.show()
    qtbot.waitExposed(w)
    with qtbot.waitSignal(w.checkpoints.play_requested):
        w.checkpoints._on_activated(items[labels.index("iter 2")])
    qtbot.waitUntil(lambda: w.policy is not None, timeout=30000)  # loaded in the background
    assert w.policy.timesteps
    qtbot.waitUntil(lambda: w.policy.steps >= 10, timeout=20000)
    w.plots.reward_plot.redraw()
    w.plots.loss_plot.redraw()
    assert w.plots.reward_plot.curve_names() == ["r_smp", "r_task", "total"]
    assert w.plots.loss_plot.curve_names() == [f"L(t={t})" for t in w.policy.timesteps]
    _, y = w.plots.reward_plot.buffer.get("r_smp")
    assert np.isfinite(y).all() and ((y >= 0) & (y <= 1)).all()
    qpos = w.policy.qpos()
    assert np.isfinite(qpos).all()
    first = w._policy_start_qpos.copy()
    w.step(1)  # pauses, steps once, and the label says where it is
    assert w.policy_paused and f"policy step {w._policy_sample.step} " in w.time_label.text()
    assert not w.back_action.isEnabled()  # a simulation does not step back
    w.reset_action.trigger()  # the episode again, from the same start state
    assert w.policy.episode_steps == 0 and np.allclose(w.policy.qpos(), first)
    assert "restarted" in w.time_label.text()
    w.step(1)
    assert w._policy_sample.episode_step == 1
    w.stop_policy_action.trigger()
    assert w.policy is None and w.back_action.isEnabled()

    w.checkpoints.tree.setCurrentItem(top)
    w.checkpoints.curves_button.click()
    assert str(run) in w.plots.runs() and "tiny" in w.plots.curves.curve_names()


@pytest.fixture
def thawed():
    """Start from an unfrozen heap and leave one behind, whatever the test froze."""
    import gc

    gc.unfreeze()
    yield gc
    gc.unfreeze()


def test_the_studio_keeps_full_collections_off_its_long_lived_objects(qtbot, make, tiny_run, thawed):
    """A full garbage collection walks every tracked object (~100-280 ms with torch and Qt loaded):
    the window freezes its long-lived objects and the modules a policy load needs at startup, but
    never a player, which sits in reference cycles and must be freed once stopped."""
    import weakref

    import app.policy_player

    gc = thawed
    w = make()
    frozen = gc.get_freeze_count()
    assert frozen > len(gc.get_objects())  # most of the heap is now out of the collector's walk
    assert not any(o is w for o in gc.get_objects())
    assert not any(o is app.policy_player.PolicyPlayer for o in gc.get_objects())  # imported before the freeze
    w.show()
    qtbot.waitExposed(w)
    run, _ = tiny_run
    assert w.play_checkpoint(str(run / "checkpoints" / "best.safetensors"))
    player = weakref.ref(w.policy)
    assert any(o is w.policy for o in gc.get_objects())  # a player stays collectable
    w.stop_policy_action.trigger()
    qtbot.waitUntil(lambda: w.policy is None, timeout=5000)
    gc.collect()
    assert player() is None  # a stopped player is freed, not kept by a freeze


def test_a_broken_checkpoint_is_a_message_not_a_crash(qtbot, make, tmp_path):
    w = make()
    bad = tmp_path / "iter_000001.safetensors"
    bad.write_bytes(b"not a checkpoint")
    assert w.play_checkpoint(str(bad)) is False
    assert "not a policy checkpoint" in w.last_error and w.policy is None
    for box in w.findChildren(QMessageBox):
        box.close()


def test_prior_editor_reads_styles_and_its_recipe_compiles(qtbot, make, tiny_run, tmp_path):
    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import load_prior
    from core.prior.recipe import Recipe, compile_recipe

    _, prior = tiny_run
    w = make()
    ed = w.prior_editor
    assert ed.set_prior(str(prior)) and ed.styles == ["happy", "sad"]
    ed.mode_masked.setChecked(True)
    ed.preset_box.setCurrentText("arms / legs / spine")
    ed.parts.cellWidget(0, 1).setCurrentText("sad")
    ed.rest_box.setCurrentText("happy")
    out = tmp_path / "recipe.json"
    assert ed.save(out)
    r = Recipe.load(out)
    p = load_prior(r.prior)
    eps = compile_recipe(r.root, p, humanoid())
    x = torch.zeros(2, p.window, p.channels)
    assert eps(x, torch.full((2,), 10)).shape == x.shape
