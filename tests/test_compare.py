"""Two checkpoints side by side: chosen together in the checkpoint browser, both policies play in
their own viewer, in lockstep, from the same initial state, each with its reward readout."""
from __future__ import annotations

import numpy as np
import pytest
from PySide6.QtCore import QItemSelectionModel

from studio_helpers import dismiss_messages, studio, tiny_prior, tiny_run  # noqa: F401

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare_runs")
    return tiny_run(root, tiny_prior(root), name="pair", iterations=3)


def _select(panel, labels: list[str]) -> None:
    tree = panel.tree
    tree.clearSelection()
    for it in panel.checkpoint_items():
        if it.text(0) in labels:
            tree.selectionModel().select(tree.indexFromItem(it), QItemSelectionModel.SelectionFlag.Select
                                         | QItemSelectionModel.SelectionFlag.Rows)


def test_two_checkpoints_play_side_by_side_from_one_start(qtbot, studio, run):
    w = studio
    panel = w.checkpoints
    panel.set_root(run.parent)
    panel.tree.expandAll()
    with qtbot.waitExposed(w):
        w.show()
    assert not panel.compare_button.isEnabled()
    _select(panel, ["iter 1"])
    assert not panel.compare_button.isEnabled(), "one checkpoint is not a comparison"
    _select(panel, ["iter 1", "iter 3"])
    assert panel.compare_button.isEnabled()
    _select(panel, ["iter 1", "iter 2", "iter 3"])
    assert not panel.compare_button.isEnabled()
    _select(panel, ["iter 1", "iter 3"])
    with qtbot.waitSignal(panel.compare_requested) as sig:
        panel.compare_button.click()
    assert sorted(p.rsplit("/", 1)[-1] for p in sig.args) == ["iter_000001.safetensors", "iter_000003.safetensors"]

    qtbot.waitUntil(lambda: w.compare_window is not None, timeout=30000)  # loaded in the background
    cw = w.compare_window
    assert cw.isVisible()
    qtbot.waitExposed(cw)
    a, b = cw.players
    assert {a.path.name, b.path.name} == {"iter_000001.safetensors", "iter_000003.safetensors"}
    # The policies step on their own threads from the moment the window opens: pause them (which
    # waits for the steps in flight) and start over as the window did, to read the start state.
    cw.toggle_play()
    cw.restart()
    assert cw.same_start and "same initial state" in cw.start_note.text()
    np.testing.assert_allclose(a.character_state()[0], b.character_state()[0])
    cw.toggle_play()

    qtbot.waitUntil(lambda: a.steps >= 8 and b.steps >= 8, timeout=30000)
    cw.toggle_play()
    assert abs(a.steps - b.steps) == 0, "the two policies are stepped in lockstep"
    for side in cw.sides:
        s = side.last
        assert s is not None and np.isfinite(s.total)
        assert f"step {s.step}" in side.readout.text() and "r_task" in side.readout.text()
        assert "r_smp" in side.readout.text() and "return" in side.readout.text()
        assert side.view.frames_per_second() >= 0
    # Different weights, same start: the two characters have moved apart.
    assert not np.allclose(a.qpos(), b.qpos())
    imgs = [s.view.grab_rgb() for s in cw.sides]
    assert all(float(i.std()) > 15 for i in imgs)

    cw.step()  # one step each, paused
    assert a.steps == b.steps and not cw.playing
    cw.restart()
    assert a.episode_steps == b.episode_steps == 0 and cw.same_start
    np.testing.assert_allclose(a.qpos(), b.qpos())
    assert all(s.readout.text().startswith("step 0") for s in cw.sides)

    cw.close()
    assert w.compare_window is None
    assert w.policy is None and w.isVisible()


def test_a_broken_checkpoint_in_a_comparison_is_a_message(qtbot, studio, run, tmp_path):
    bad = tmp_path / "iter_000009.safetensors"
    bad.write_bytes(b"not a checkpoint")
    w = studio
    assert not w.compare_checkpoints(str(run / "checkpoints" / "iter_000001.safetensors"), str(bad))
    assert "Cannot compare iter_000009.safetensors" in w.last_error and w.compare_window is None
    dismiss_messages(w)
    w.last_error = ""
    assert w.load_comparison(str(run / "checkpoints" / "iter_000001.safetensors"), str(bad))  # as a click does
    qtbot.waitUntil(lambda: "Cannot compare iter_000009.safetensors" in w.last_error, timeout=30000)
    assert w.compare_window is None
    dismiss_messages(w)


def test_after_one_policy_fails_neither_steps_alone(qtbot, studio, run, monkeypatch):
    """A step that raises stops both and disables the buttons; the Right-arrow shortcut (step) must
    not then step the healthy side on its own, out of lockstep with the one shown stopped."""
    from app.policy_player import PolicyPlayer

    compute = PolicyPlayer.compute_step

    def failing(self):
        if self.path.name == "iter_000003.safetensors" and self._computed >= 3:
            raise FloatingPointError("the simulation blew up")
        return compute(self)

    monkeypatch.setattr(PolicyPlayer, "compute_step", failing)
    w = studio
    with qtbot.waitExposed(w):
        w.show()
    ck = run / "checkpoints"
    assert w.compare_checkpoints(str(ck / "iter_000001.safetensors"), str(ck / "iter_000003.safetensors"))
    cw = w.compare_window
    qtbot.waitUntil(lambda: bool(cw.failed), timeout=30000)
    assert "blew up" in cw.start_note.text() and not cw.step_button.isEnabled()
    a, b = cw.players
    before = (a.steps, b.steps)
    cw.step()  # what the Right-arrow shortcut calls
    cw.restart()  # (R)
    assert (a.steps, b.steps) == before, "a stopped comparison stepped one side alone"
    cw.close()
