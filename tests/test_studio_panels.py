"""Studio panels without GL: plots, motions, prior editor (run on Qt's offscreen platform too)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import QSettings

from core.jobs.run_dir import RunDir
from viewers.plots import RingBuffer, StreamPlot, ema


@pytest.fixture
def settings(tmp_path):
    s = QSettings(str(tmp_path / "studio.ini"), QSettings.Format.IniFormat)
    yield s
    s.sync()


# --- plots ------------------------------------------------------------------------------------

def test_ring_buffer_keeps_the_newest_samples_in_order():
    rb = RingBuffer(4)
    for i in range(6):
        rb.append(i, {"a": i * 10, "b": None if i == 5 else i})
    x, a = rb.get("a")
    assert list(x) == [2, 3, 4, 5] and list(a) == [20, 30, 40, 50]
    _, b = rb.get("b")
    assert np.isnan(b[-1]) and list(b[:3]) == [2, 3, 4]


def test_ema_smooths_debiased_and_skips_nan():
    y = [1.0, 1.0, float("nan"), 1.0]
    out = ema(y, 0.9)
    assert np.allclose(out[[0, 1, 3]], 1.0) and np.isnan(out[2])
    assert np.array_equal(ema([1, 2, 3], 0), [1, 2, 3])


def test_stream_plot_one_curve_per_series(qtbot):
    p = StreamPlot("t", capacity=10, redraw_ms=0)
    qtbot.addWidget(p)
    for i in range(15):
        p.append(**{"L(t=22)": i, "L(t=8)": 2 * i})
    assert p.curve_names() == ["L(t=22)", "L(t=8)"]
    x, y = p._curves["L(t=8)"].getData()
    assert len(x) == 10 and y[-1] == 28
    p.clear_samples()
    assert p.curve_names() == [] and len(p.buffer) == 0


def test_a_dashed_series_leaves_the_one_it_covers_in_view(qtbot):
    from PySide6.QtCore import Qt

    p = StreamPlot("t", capacity=10, redraw_ms=0, dashed=("total",))
    qtbot.addWidget(p)
    p.append(r_smp=0.5, total=0.5)  # imitation: task weight 0, so the total is r_smp
    styles = {n: p._curves[n].opts["pen"].style() for n in p.curve_names()}
    assert styles == {"r_smp": Qt.PenStyle.SolidLine, "total": Qt.PenStyle.DashLine}


def _write_run(path: Path, n: int, scale: float) -> Path:
    path.mkdir(parents=True)
    with open(path / "metrics.jsonl", "w") as f:
        for i in range(1, n + 1):
            f.write(json.dumps({"iteration": i, "reward_total_mean": scale * i, "sps": 100.0}) + "\n")
        f.write('{"iteration": ')  # a torn last line from a killed worker
    return path


def test_plots_panel_live_and_training_curves(qtbot, tmp_path):
    from app.panels.plots import PlotsPanel

    panel = PlotsPanel()
    qtbot.addWidget(panel)
    panel.set_noise_levels([22, 15, 8])
    panel.loss_plot.redraw_ms = panel.reward_plot.redraw_ms = 0
    for k in range(5):
        panel.append_live([0.1, 0.2, 0.3], r_smp=0.5, r_task=0.2, total=0.35)
    assert panel.loss_plot.curve_names() == ["L(t=22)", "L(t=15)", "L(t=8)"]
    assert panel.reward_plot.curve_names() == ["r_smp", "r_task", "total"]
    panel.append_live(None, r_smp=None, r_task=0.1, total=0.05)  # no prior: a gap in r_smp

    fresh = tmp_path / "just_started"
    fresh.mkdir()
    panel.add_run(fresh)  # listed, no metrics line yet: the title says so rather than asking for a run
    assert "no metrics yet" in panel.curves.getPlotItem().titleLabel.text
    panel.run_list.takeItem(0)
    a = _write_run(tmp_path / "run_a", 10, 1.0)
    b = _write_run(tmp_path / "run_b", 6, 2.0)
    panel.add_run(a)
    panel.add_run(b)
    panel.add_run(a)  # once only
    assert panel.runs() == [str(a), str(b)]
    assert panel.metric_box.currentText() == "reward_total_mean"
    assert panel.curves.curve_names() == ["run_a", "run_b"]
    panel.smooth_slider.setValue(0)
    assert panel.curves.smoothed("run_b")[-1] == 12.0
    panel.run_list.item(1).setCheckState(panel.run_list.item(0).checkState().Unchecked)
    assert panel.curves.curve_names() == ["run_a"]
    with open(a / "metrics.jsonl", "a") as f:  # the run goes on: the panel follows it
        f.write('\n{"iteration": 11, "reward_total_mean": 11.0}\n')
    panel.refresh()
    x, _ = panel.curves._series["run_a"]
    assert x[-1] == 11


# --- motions ----------------------------------------------------------------------------------

def test_motions_panel_lists_clips_plays_and_survives_a_bad_bvh(qtbot, settings, tmp_path):
    from app.panels.motions import MotionsPanel

    panel = MotionsPanel(settings)
    qtbot.addWidget(panel)
    top = panel.tree.topLevelItem(0)
    names = [top.child(i).text(0) for i in range(top.childCount())]
    assert "walk" in names
    walk = top.child(names.index("walk"))
    with qtbot.waitSignal(panel.motion_loaded, timeout=10000) as sig:
        panel._on_item(walk)
    motion, path = sig.args
    assert motion.num_frames > 10 and path.endswith("humanoid3d_walk.txt")

    bad = tmp_path / "clips" / "broken.bvh"
    bad.parent.mkdir()
    bad.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                   " End Site\n {\n OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.033\n0 0 0\n")
    with qtbot.waitSignal(panel.error, timeout=10000) as err:
        assert panel.import_file(bad) is False
    assert "broken.bvh" in err.args[0] and "retarget map" in err.args[0]
    assert "broken.bvh" in panel.message.text()
    assert panel.current_path == path  # the walk stays current

    panel.add_folder(bad.parent)
    again = MotionsPanel(settings)  # folders persist
    qtbot.addWidget(again)
    labels = [again.tree.topLevelItem(i).text(0) for i in range(again.tree.topLevelItemCount())]
    assert "clips" in labels
    folder = again.tree.topLevelItem(labels.index("clips"))
    assert folder.child(0).text(0) == "broken.bvh"
    again.remove_folder(str(bad.parent.resolve()))
    assert again.folders() == []


# --- prior editor -----------------------------------------------------------------------------

def test_prior_editor_builds_saves_and_loads_recipes(qtbot, settings, tmp_path):
    from app.panels.prior_editor import UNCOND, PriorEditorPanel
    from core.prior.recipe import Recipe

    from tests.studio_helpers import tiny_prior

    panel = PriorEditorPanel(settings)
    qtbot.addWidget(panel)
    assert panel.set_prior(str(tiny_prior(tmp_path)))  # styles "happy" and "sad", read from its header
    assert panel.styles == ["happy", "sad"]
    panel.name_edit.setText("happy walk")
    panel.mode_style.setChecked(True)
    panel.style_box.setCurrentText("happy")
    panel.cfg_slider.setValue(25)
    r = panel.recipe()
    assert r.root == {"kind": "style", "style": "happy", "cfg_weight": 2.5}
    assert json.loads(panel.preview.toPlainText())["root"]["style"] == "happy"

    panel.mode_masked.setChecked(True)
    panel.preset_box.setCurrentText("upper / lower")
    panel.parts.cellWidget(0, 1).setCurrentText("sad")
    panel.rest_box.setCurrentText(UNCOND)
    r = panel.recipe()
    assert [p["groups"] for p in r.root["parts"]] == [["upper"], ["lower"]]
    assert r.root["parts"][0]["recipe"]["style"] == "sad" and r.root["rest"] == {"kind": "uncond"}
    out = tmp_path / "r.json"
    assert panel.save(out)
    assert Recipe.load(out) == r

    fresh = PriorEditorPanel(None)
    qtbot.addWidget(fresh)
    assert fresh.load(out)
    assert fresh.mode_masked.isChecked() and fresh.recipe() == r
    assert fresh.part_rows()[0] == ("upper", "sad", 1.0)

    panel.prior_edit.setText("")
    panel._changed()
    assert "Choose a prior" in panel.status.text()
    with qtbot.waitSignal(panel.error):
        assert panel.save(tmp_path / "bad.json") is False


def test_prior_editor_refuses_what_a_training_job_would(qtbot, tmp_path):
    """A style the prior lacks, overlapping masks and a file that is not a prior are refused in the
    editor (status and Save), not hours later by the job: the checks are the trainer's."""
    from app.panels.prior_editor import PriorEditorPanel
    from core.prior.recipe import Recipe, masked, style
    from tests.studio_helpers import tiny_prior

    prior = str(tiny_prior(tmp_path))
    panel = PriorEditorPanel(None)
    qtbot.addWidget(panel)

    lacking = tmp_path / "zombie.json"
    Recipe(prior=prior, root=style("zombie"), name="z").save(lacking)
    assert panel.load(lacking)  # loaded and shown as the file says it...
    assert panel.style_box.currentText() == "zombie"
    assert json.loads(panel.preview.toPlainText())["root"]["style"] == "zombie"
    assert "unknown style 'zombie'" in panel.status.text() and "happy, sad" in panel.status.text()
    assert not panel.save(tmp_path / "out.json") and not (tmp_path / "out.json").exists()  # ...but not saved
    panel.style_box.setCurrentText("sad")
    assert panel.status.text().startswith("Recipe ") and panel.save(tmp_path / "out.json")

    overlap = tmp_path / "overlap.json"
    Recipe(prior=prior, root=masked([(["upper"], style("happy")), (["upper"], style("sad"))])).save(overlap)
    assert panel.load(overlap)
    assert "overlaps" in panel.status.text()
    assert not panel.save(tmp_path / "overlap_out.json")

    not_a_prior = tmp_path / "policy.safetensors"
    not_a_prior.write_bytes(b"not a checkpoint at all")
    with qtbot.waitSignal(panel.error):
        assert panel.set_prior(str(not_a_prior)) is False
    assert json.loads(panel.preview.toPlainText())["prior"] == str(not_a_prior)  # the box shows what Save would write
    assert "cannot read the prior" in panel.status.text()
    assert not panel.save(tmp_path / "bad_prior.json")
    panel.mode_style.setChecked(True)
    panel.style_box.setCurrentText("happy")
    panel.prior_edit.setText(prior)  # typed, not confirmed: Save reads it before it writes
    assert panel.save(tmp_path / "typed.json") and Recipe.load(tmp_path / "typed.json").prior == prior


# --- checkpoints ------------------------------------------------------------------------------

def test_checkpoint_browser_tells_a_stopped_run_from_a_running_one(qtbot, settings, tmp_path):
    """A run whose trainer was killed (its events end at a start) reads "stopped", not "running";
    while a process holds its folder it reads "running"."""
    from app.panels.checkpoints import CheckpointsPanel
    from core.files import folder_lock

    run = RunDir(tmp_path / "runs" / "speed")
    run.create()
    run.append_metrics({"iteration": 1, "samples": 8})
    run.event("started", iteration=0)
    panel = CheckpointsPanel(settings)
    qtbot.addWidget(panel)

    def shown() -> str:
        panel.set_root(tmp_path / "runs")
        return next(it for it in panel._items() if it.text(0) == "speed").text(1)

    assert shown() == "stopped"
    with folder_lock(run.path, "a training"):
        assert shown() == "running"
    run.event("finished", iteration=1)
    assert shown() == "finished"


def test_checkpoint_browser_exports_the_selected_policy_as_onnx(qtbot, settings, tmp_path, monkeypatch):
    """Export… on the demo's target-speed checkpoint: the file dialog's choice gets a real ONNX model,
    written off the GUI thread and told in the status; an unwritable choice is told as an error."""
    import onnxruntime as ort
    import torch
    from PySide6.QtCore import QItemSelectionModel

    from app.panels import checkpoints
    from core.rl.checkpoint import load_policy

    panel = checkpoints.CheckpointsPanel(settings)
    qtbot.addWidget(panel)
    panel.set_root(tmp_path / "no_runs_here")
    panel.tree.expandAll()
    panel.tree.clearSelection()  # (a fresh panel selects the walk demo's checkpoint, to play)
    assert not panel.export_button.isEnabled()
    item = next(it for it in panel.checkpoint_items() if it.parent().text(0) == "demo/target_speed")
    panel.tree.selectionModel().select(panel.tree.indexFromItem(item), QItemSelectionModel.SelectionFlag.ClearAndSelect
                                       | QItemSelectionModel.SelectionFlag.Rows)
    assert panel.export_button.isEnabled()
    asked = {}

    def choose(parent, title, default, filters):
        asked.update(title=title, default=default)
        return str(tmp_path / "out" / "speed"), filters  # no suffix typed: .onnx is added

    monkeypatch.setattr(checkpoints.QFileDialog, "getSaveFileName", staticmethod(choose))
    statuses, errors = [], []
    panel.status.connect(statuses.append)
    panel.error.connect(errors.append)
    panel.export_button.click()
    qtbot.waitUntil(lambda: any(s.startswith("Exported") for s in statuses), timeout=60000)
    assert not errors and asked["default"].endswith("target_speed_" + Path(item.data(0, checkpoints.PATH_ROLE)).stem
                                                   + ".onnx")
    out = tmp_path / "out" / "speed.onnx"
    net, header = load_policy(item.data(0, checkpoints.PATH_ROLE))
    obs = np.random.default_rng(1).normal(size=(5, int(header["obs_size"]))).astype(np.float32)
    action, _ = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(None, {"obs": obs})
    with torch.no_grad():
        np.testing.assert_allclose(action, net.mean_action(torch.as_tensor(obs)).numpy(), atol=2e-5)
    assert str(out) in statuses[-1] and settings.value(checkpoints.EXPORT_KEY) == str(out.parent)

    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    monkeypatch.setattr(checkpoints.QFileDialog, "getSaveFileName",
                        staticmethod(lambda *a: (str(blocker / "p.onnx"), "")))
    panel.export_button.click()
    qtbot.waitUntil(lambda: bool(errors), timeout=60000)
    assert errors[0].startswith("Export failed") and str(blocker) in errors[0]
    qtbot.waitUntil(lambda: panel.export_button.isEnabled(), timeout=5000)  # free again once the work is over

def test_checkpoint_browser_shows_each_checkpoints_evaluation(qtbot, settings, tmp_path):
    """A real tiny run, its iteration-1 checkpoint evaluated: that row and the run's row show the
    evaluation (headline in the Eval column, the rest in its tooltip); the unevaluated one shows none."""
    from app.panels.checkpoints import CheckpointsPanel
    from core.rl.evaluate import evaluate
    from studio_helpers import tiny_prior, tiny_run

    run = tiny_run(tmp_path, tiny_prior(tmp_path), episode_seconds=1.0)
    ev = evaluate(run, checkpoint=str(run / "checkpoints" / "iter_000001.safetensors"), episodes=2)
    panel = CheckpointsPanel(settings)
    qtbot.addWidget(panel)
    panel.set_root(run.parent)
    col = [panel.tree.headerItem().text(i) for i in range(panel.tree.columnCount())].index("Eval")
    rows = {it.text(0): it for it in panel.checkpoint_items() if not it.parent().text(0).startswith("demo/")}
    one, two = rows["iter 1"], rows["iter 2"]
    assert one.text(col) == f"return {ev['normalized_task_return']:.3f}, falls {ev['fall_rate']:.0%}"
    assert two.text(col) == "" and two.toolTip(col) == ""
    tip = one.toolTip(col)
    assert tip.startswith("Evaluated at iteration 1") and f"episodes: {ev['episodes']}" in tip
    assert "SMP reward by speed" in tip  # the run's reward is SMP: what it paid, still / slow / moving
    shown = [b for b in ("still", "slow", "moving") if ev[f"prior_windows_{b}"]]
    assert shown and all(f"  {b} {ev[f'prior_windows_{b}']:.0%}" in tip for b in shown)
    assert "Speed reached by goal speed" in tip  # target speed: how close it held the speed it was asked
    for i in range(ev["speed_tracking_bins"]):
        lo, hi, v = (ev[f"speed_tracking_{i}_{k}"] for k in ("goal_low", "goal_high", "speed"))
        assert f"  goal {lo:g}-{hi:g}: " + ("no steps" if v is None else f"{v:.2f} ± ") in tip
    top = one.parent()
    assert top.text(col) == one.text(col) + " (iter 1)" and top.toolTip(col) == tip
    from app.panels.checkpoints import run_origin
    from core.jobs.run_dir import RunDir
    spec = RunDir(run).read_spec()
    assert top.toolTip(0) == f"{run}\n{run_origin(spec)}" and run_origin(spec).startswith(f"seed {spec['config']['seed']}, ")
    assert run_origin({"config": {"seed": 3}, "code": {"commit": "0123456789abcdef", "dirty": True}}) == \
        "seed 3, code 0123456789 with uncommitted changes"
    assert run_origin({"config": {"seed": 3}}) == "seed 3, code version not recorded"


def test_prior_editor_keeps_a_masked_recipes_rest_weight(qtbot, tmp_path):
    from app.panels.prior_editor import PriorEditorPanel
    from core.prior.recipe import Recipe, masked, style
    from tests.studio_helpers import tiny_prior

    prior = str(tiny_prior(tmp_path))
    r = Recipe(prior=prior, root=masked([(["upper"], style("happy", 1.5))], rest=style("sad", 2.0)), name="mix")
    r.save(tmp_path / "mix.json")
    panel = PriorEditorPanel(None)
    qtbot.addWidget(panel)
    assert panel.load(tmp_path / "mix.json")
    assert panel.checked_recipe() == r and panel.cfg_label.text() == "CFG 2.0 (rest)"
    assert panel.save(tmp_path / "again.json") and Recipe.load(tmp_path / "again.json") == r


def test_prior_editor_finds_a_project_prior_from_any_folder(qtbot, tmp_path, monkeypatch):
    """A recipe naming a prior relative to the project (as the shipped ones do) checks and saves from a
    studio started elsewhere, as the trainer finds it."""
    from app.panels.prior_editor import PriorEditorPanel

    monkeypatch.chdir(tmp_path)
    panel = PriorEditorPanel(None)
    qtbot.addWidget(panel)
    assert panel.set_prior("resources/demo/priors/walk_jog_run/prior.safetensors")
    assert panel.status.text().startswith("Recipe ") and panel.save(tmp_path / "r.json")


def test_prior_editor_adds_and_removes_masked_parts(qtbot, tmp_path):
    from app.panels.prior_editor import PriorEditorPanel
    from tests.studio_helpers import tiny_prior

    panel = PriorEditorPanel(None)
    qtbot.addWidget(panel)
    assert panel.set_prior(str(tiny_prior(tmp_path)))
    panel.mode_masked.setChecked(True)
    panel.preset_box.setCurrentText("arms / legs / spine")
    panel.add_part_button.click()  # every group but upper/lower is used: the new part takes one of those
    groups = [g for g, _, _ in panel.part_rows()]
    assert len(groups) == 6 and groups[-1] == "upper"
    assert "overlaps" in panel.status.text()  # upper overlaps the arms and the spine: refused, not saved
    panel.parts.setCurrentCell(5, 0)
    panel.remove_part_button.click()
    assert [g for g, _, _ in panel.part_rows()] == groups[:-1] and panel.status.text().startswith("Recipe ")
    panel.parts.setCurrentCell(0, 0)
    panel.remove_part_button.click()  # the right arm's channels go to the rest
    r = panel.checked_recipe()
    assert [p["groups"] for p in r.root["parts"]] == [["left_arm"], ["right_leg"], ["left_leg"], ["spine"]]
    while panel.parts.rowCount() > 1:
        panel.remove_part_button.click()
    assert not panel.remove_part_button.isEnabled()  # a masked recipe keeps at least one part
    panel.remove_part()
    assert panel.parts.rowCount() == 1


def test_a_failed_run_says_why_and_a_missing_runs_folder_is_named(qtbot, settings, tmp_path):
    from app.panels.checkpoints import CheckpointsPanel
    from core.jobs.run_dir import RunDir

    rd = RunDir(tmp_path / "runs" / "broke")
    rd.create()
    rd.event("started", iteration=0)
    rd.event("failed", iteration=7, message="interrupted (Ctrl+C); the last checkpoint is kept")
    panel = CheckpointsPanel(settings)
    qtbot.addWidget(panel)
    panel.set_root(tmp_path / "runs")
    top = next(panel.tree.topLevelItem(i) for i in range(panel.tree.topLevelItemCount())
               if panel.tree.topLevelItem(i).text(0) == "broke")
    assert top.text(1) == "failed" and top.toolTip(1) == ("failed at iteration 7: interrupted (Ctrl+C); the last "
                                                          "checkpoint is kept")
    with qtbot.waitSignal(panel.error) as said:
        panel.set_root(tmp_path / "nowhere")
    assert "no such folder" in said.args[0]
