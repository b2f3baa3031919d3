"""The prior editor's Preview and Inspect: real (random-weight) priors sampled and judged in the
background, samples in the Motions dock, curves in the Plots dock's Inspection tab.

Panel tests run on Qt's offscreen platform; the one that plays a sample in the studio window
needs the GL viewer (marked ``gl``: under Xvfb in CI).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from PySide6.QtCore import QSettings, Qt, QTimer

from studio_helpers import rest_motion, tiny_prior

WAIT_MS = 120_000  # the machine is shared with training runs: be generous


@pytest.fixture
def settings(tmp_path):
    s = QSettings(str(tmp_path / "studio.ini"), QSettings.Format.IniFormat)
    yield s
    s.sync()


@pytest.fixture(scope="module")
def prior(tmp_path_factory) -> Path:
    """A random-weight prior with styles "happy" and "sad" (fast to sample)."""
    return tiny_prior(tmp_path_factory.mktemp("preview_prior"))


def _save_prior(path: Path, config, character_id: str | None = None) -> Path:
    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import save_prior
    from core.diffusion.denoiser import Denoiser
    from core.diffusion.schedule import NoiseSchedule
    from core.motion.features import FeatureNormalizer, feature_layout

    torch.manual_seed(0)
    layout = feature_layout(humanoid())
    if character_id:
        layout = dataclasses.replace(layout, character_id=character_id)
    net = Denoiser(config).eval()
    norm = FeatureNormalizer(mean=np.zeros(114), std=np.ones(114))
    return save_prior(path, model=net, ema=net, normalizer=norm, layout=layout, schedule=NoiseSchedule(50),
                      styles=["happy", "sad"], data_summary={}, step=0)


@pytest.fixture(scope="module")
def paper_size_prior(tmp_path_factory) -> Path:
    """The paper's denoiser size (2 layers, width 256): sampling it takes long enough to watch the GUI."""
    from core.diffusion.denoiser import DenoiserConfig

    return _save_prior(tmp_path_factory.mktemp("big_prior") / "prior", DenoiserConfig(num_styles=2))


@pytest.fixture(scope="module")
def foreign_prior(tmp_path_factory) -> Path:
    from core.diffusion.denoiser import DenoiserConfig

    cfg = DenoiserConfig(width=32, layers=1, heads=2, mlp_ratio=2, num_styles=2, time_channels=32)
    return _save_prior(tmp_path_factory.mktemp("foreign_prior") / "prior", cfg, character_id="robot_dog")


@pytest.fixture
def editor(qtbot):
    from app.panels.prior_editor import PriorEditorPanel

    panel = PriorEditorPanel(None)
    qtbot.addWidget(panel)
    yield panel
    panel.previewer.wait(WAIT_MS)  # no sampling thread outlives its test


def _walk():
    from core.motion.embedded import available_deepmimic_clips
    from core.motion.loaders import load_any

    return load_any(available_deepmimic_clips()["walk"])


def _click(qtbot, button) -> None:
    assert button.isEnabled(), button.text()
    qtbot.mouseClick(button, Qt.MouseButton.LeftButton)


# --- preview --------------------------------------------------------------------------------------

def test_preview_samples_the_recipe_into_the_motions_dock(qtbot, editor, settings, prior):
    from app.panels.motions import SAMPLES_GROUP, MotionsPanel
    from core.character.humanoid import humanoid
    from core.prior.preview import recipe_eps, sample_motions

    motions = MotionsPanel(settings)
    qtbot.addWidget(motions)
    editor.samples_ready.connect(motions.show_samples)
    assert editor.set_prior(str(prior))
    editor.mode_style.setChecked(True)
    editor.style_box.setCurrentText("happy")
    editor.cfg_slider.setValue(25)
    pv = editor.previewer
    pv.samples_spin.setValue(5)
    pv.steps_spin.setValue(7)
    pv.seed_spin.setValue(4)
    chosen = []
    motions.clip_chosen.connect(lambda m, _p: chosen.append(m))
    with qtbot.waitSignal(motions.motion_loaded, timeout=WAIT_MS) as played:
        _click(qtbot, pv.preview_button)
    assert chosen == []  # the sample a Preview plays by itself is not a clip the user chose to inspect
    items = motions.sample_items()
    assert len(items) == 5 and motions.samples_group.text(0) == SAMPLES_GROUP
    assert [i.text(0) for i in items] == [f"sample {k}" for k in range(1, 6)]
    assert played.args[0] is motions.samples[0]  # the first sample plays
    assert motions.tree.currentItem() is items[0]
    assert "happy ×2.5" in pv.message.text() and not pv.busy and pv.preview_button.isEnabled()

    # The samples are those of the recipe's composed ε with this seed and step count.
    spec = humanoid()
    expect = sample_motions(*recipe_eps(editor.recipe(), spec), spec, n=5, steps=7, seed=4)
    for got, want in zip(motions.samples, expect):
        assert got.num_frames == 10 and got.fps == 30.0
        assert np.allclose(got.root_pos, want.root_pos, atol=1e-6)
        assert np.allclose(got.joint_rot, want.joint_rot, atol=1e-6)

    with qtbot.waitSignal(motions.motion_loaded, timeout=5000) as clicked:
        motions._on_item(items[2])  # clicking another sample plays it
    assert clicked.args[0] is motions.samples[2] and chosen == [motions.samples[2]]  # and it is the one to inspect

    # Another seed is another draw, and it replaces the last one under the same group.
    pv.seed_spin.setValue(5)
    pv.samples_spin.setValue(3)
    with qtbot.waitSignal(motions.motion_loaded, timeout=WAIT_MS):
        _click(qtbot, pv.preview_button)
    tops = [motions.tree.topLevelItem(i).text(0) for i in range(motions.tree.topLevelItemCount())]
    assert tops.count(SAMPLES_GROUP) == 1 and len(motions.sample_items()) == 3
    assert not np.allclose(motions.samples[0].root_pos, expect[0].root_pos)


def test_gui_answers_while_sampling_and_a_second_click_is_refused(qtbot, editor, paper_size_prior):
    assert editor.set_prior(str(paper_size_prior))
    editor.mode_style.setChecked(True)
    editor.style_box.setCurrentText("sad")
    editor.cfg_slider.setValue(20)  # guidance: two denoiser passes per step
    pv = editor.previewer
    pv.samples_spin.setValue(64)
    pv.steps_spin.setValue(50)
    ready = []
    editor.samples_ready.connect(lambda m, d: ready.append(m))
    ticks: list[float] = []
    timer = QTimer()
    timer.setInterval(20)
    timer.timeout.connect(lambda: ticks.append(time.monotonic()))
    timer.start()

    t0 = time.monotonic()
    _click(qtbot, pv.preview_button)
    click_s = time.monotonic() - t0
    assert pv.busy and pv.busy_bar.isVisibleTo(editor) and not pv.preview_button.isEnabled()
    assert pv.preview() is False and "Busy" in pv.message.text()  # refused, not queued twice
    qtbot.waitUntil(lambda: not pv.busy, timeout=WAIT_MS)
    t1 = time.monotonic()
    timer.stop()

    qtbot.waitUntil(lambda: len(ready) == 1, timeout=5000)
    assert len(ready[0]) == 64 and not pv.busy_bar.isVisibleTo(editor)
    busy_s = t1 - t0
    assert busy_s > 0.3, f"sampling took only {busy_s:.2f} s: too quick to tell whether the GUI was blocked"
    assert click_s < 0.25 * busy_s, f"the click returned after {click_s:.2f} s of {busy_s:.2f} s"
    during = [t for t in ticks if t0 < t < t1]
    gaps = np.diff([t0] + during + [t1])
    assert len(during) >= 5 and gaps.max() < 1.0, (len(during), float(gaps.max()), busy_s)
    assert len(ready) == 1  # the refused click did not start a second draw


def test_preview_errors_are_messages_in_the_panel(qtbot, editor, prior, foreign_prior, tmp_path):
    from core.prior.recipe import Recipe, style

    pv = editor.previewer
    failed = []
    pv.work.failed.connect(lambda label, reason: failed.append(reason))
    editor.samples_ready.connect(lambda *a: pytest.fail("no samples expected"))

    # No prior chosen: refused before any work starts.
    assert pv.preview() is False and not pv.busy
    assert "prior" in pv.message.text().lower()

    # A recipe naming a style the prior lacks (loaded from a file, so the style box has it): refused
    # before any work starts, as the editor's header check knows the prior's styles.
    editor.set_recipe(Recipe(prior=str(prior), root=style("angry", 1.5)))
    assert editor.recipe().root["style"] == "angry"
    _click(qtbot, pv.preview_button)
    assert not pv.busy and "'angry'" in pv.message.text() and "happy, sad" in pv.message.text()
    editor.style_box.setCurrentText("happy")  # fixed: the refusal of the recipe before goes
    assert pv.message.text() == ""

    # A prior for another character: only loading it tells, so the background work fails and says so.
    assert editor.set_prior(str(foreign_prior))
    editor.mode_uncond.setChecked(True)
    _click(qtbot, pv.preview_button)
    qtbot.waitUntil(lambda: len(failed) == 1, timeout=WAIT_MS)
    assert "robot_dog" in pv.message.text() and "character" in pv.message.text()

    # A corrupt checkpoint: not even its header reads, so it is refused up front too.
    bad = tmp_path / "broken.safetensors"
    bad.write_bytes(b"\x00" * 64)
    editor.prior_edit.setText(str(bad))
    editor._changed()
    _click(qtbot, pv.preview_button)
    assert not pv.busy and "broken.safetensors" in pv.message.text()
    assert "Traceback" not in " ".join(failed) and len(failed) == 1
    assert pv.preview_button.isEnabled() and not pv.busy  # ready for the next try


# --- inspection -----------------------------------------------------------------------------------

def test_inspect_draws_the_curves_core_computes(qtbot, editor, prior):
    from app.panels.plots import PlotsPanel
    from core.character.humanoid import humanoid
    from core.diffusion.checkpoint import load_prior
    from core.eval.inspect_prior import inspect
    from core.prior.recipe import compile_recipe

    plots = PlotsPanel()
    qtbot.addWidget(plots)
    editor.inspection_ready.connect(plots.add_inspection)
    pv = editor.previewer
    assert not pv.inspect_button.isEnabled()
    assert pv.inspect() is False and "load one" in pv.message.text()

    assert editor.set_prior(str(prior))
    editor.mode_style.setChecked(True)
    editor.style_box.setCurrentText("sad")
    editor.cfg_slider.setValue(15)
    pv.seed_spin.setValue(3)
    walk = _walk()
    pv.set_clip(walk, "")
    assert "walk" in pv.clip_label.text()
    with qtbot.waitSignal(editor.inspection_ready, timeout=WAIT_MS) as sig:
        _click(qtbot, pv.inspect_button)
    label = sig.args[0]
    assert label == "walk · sad ×1.5 · seed 3"
    assert plots.tabs.currentWidget() is plots.inspection

    spec = humanoid()
    p = load_prior(prior)
    want = inspect(p, walk, eps_fn=compile_recipe(editor.recipe().root, p, spec), seed=3)["curves"]
    tab = plots.inspection
    assert tab.curve_names() == [tab.curve_name(label, k) for k in want]
    for kind, ys in want.items():
        x, y = tab.curve_data(tab.curve_name(label, kind))
        assert list(x) == list(range(50))
        assert np.allclose(y, ys, rtol=1e-5, atol=0), kind
    # The recipe matters: the unconditional ε gives other numbers.
    uncond = inspect(p, walk, seed=3)["curves"]["real"]
    assert not np.allclose(tab.curve_data(tab.curve_name(label, "real"))[1], uncond, rtol=1e-3)

    # A second clip is added beside the first, for comparison. It is one window long, as a prior
    # sample is: played twice as fast it has no window, so that perturbation is left out.
    pv.set_clip(rest_motion(10, step=0.03, name="slide"), "")
    pv.seed_spin.setValue(0)
    with qtbot.waitSignal(editor.inspection_ready, timeout=WAIT_MS) as sig2:
        _click(qtbot, pv.inspect_button)
    assert sig2.args[0] == "slide · sad ×1.5"
    assert [tab.list.item(i).text() for i in range(tab.list.count())] == [label, "slide · sad ×1.5"]
    assert list(sig2.args[1]["curves"]) == [k for k in want if k != "time warp x2"]
    assert len(tab.curve_names()) == 2 * len(want) - 1
    pen_a = tab._items[tab.curve_name(label, "real")].opts["pen"]
    pen_b = tab._items[tab.curve_name("slide · sad ×1.5", "real")].opts["pen"]
    assert pen_a.color() == pen_b.color() and pen_a.style() != pen_b.style()
    # The legend names each perturbation's colour and each clip's dash once.
    assert tab.legend_labels() == list(want) + [label, "slide · sad ×1.5"]

    _click(qtbot, tab.clear_button)
    assert tab.curve_names() == [] and tab.list.count() == 0 and tab.legend_labels() == []


# --- in the studio window (GL viewer) -----------------------------------------------------------

@pytest.mark.gl
def test_preview_plays_a_sample_in_the_viewer(qtbot, tmp_path, prior):
    from app.panels.motions import SAMPLES_GROUP
    from app.studio import make_window, studio_settings

    w = make_window(studio_settings(tmp_path / "studio.ini"), tmp_path / "runs")
    qtbot.addWidget(w)
    try:
        w.resize(1100, 800)
        w.show()
        qtbot.waitExposed(w)
        ed = w.prior_editor
        assert ed.set_prior(str(prior))
        ed.previewer.samples_spin.setValue(8)
        _click(qtbot, ed.previewer.preview_button)
        qtbot.waitUntil(lambda: len(w.motions.sample_items()) == 8, timeout=WAIT_MS)
        first = w.motions.samples[0]
        assert w.motions.samples_group.text(0) == SAMPLES_GROUP
        assert w.player.motion is first and w.player.playing
        # It plays and loops: the clock runs past the 0.3 s window and starts over.
        seen = []
        qtbot.waitUntil(lambda: seen.append(w.player.time) or (len(seen) > 2 and seen[-1] < max(seen) - 0.1),
                        timeout=20_000)
        assert max(seen) > 0.2
        assert ed.previewer.clip is first  # what Inspect would judge now: no clip was chosen before

        with qtbot.waitSignal(ed.inspection_ready, timeout=WAIT_MS):
            _click(qtbot, ed.previewer.inspect_button)
        qtbot.waitUntil(lambda: w.plots.tabs.currentWidget() is w.plots.inspection, timeout=5000)
        assert any(n.startswith("sample 1 · ") for n in w.plots.inspection.curve_names())
        ed.previewer.wait(WAIT_MS)

        # A clip the user loads is the one to inspect, and a later Preview's first sample leaves it so.
        from core.motion.storage import save_motion

        clip = tmp_path / "rest.npz"
        save_motion(rest_motion(12, name="rest"), clip)
        assert w.motions.load(clip) and ed.previewer.clip.name == "rest"
        _click(qtbot, ed.previewer.preview_button)
        qtbot.waitUntil(lambda: w.player.motion is not None and w.player.motion.name == "sample 1", timeout=WAIT_MS)
        assert ed.previewer.clip.name == "rest"
        ed.previewer.wait(WAIT_MS)
    finally:
        w.close()
