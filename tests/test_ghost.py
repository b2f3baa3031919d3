"""The ghost: its track (which clip, when, where), moderngl drawing that lines up with MuJoCo's
picture, and the studio's ghost of a pinned clip, of the run's reference clips and of prior samples."""
from __future__ import annotations

import numpy as np
import pytest

from studio_helpers import dismiss_messages, rest_motion, shown_view, studio, tiny_prior, tiny_run  # noqa: F401


@pytest.fixture(scope="module")
def spec_model():
    from core.character.humanoid import humanoid
    from viewers.offscreen import scene_model

    return humanoid(), scene_model()


# --- the track (no GL) ---------------------------------------------------------------------------

def test_clip_track_anchors_each_play_through_at_the_character(spec_model):
    from app.ghost import HOLD_SECONDS, clip_track

    spec, model = spec_model
    clip = rest_motion(frames=31, step=0.02)  # 1 s, sliding 0.6 m along +x
    track = clip_track(clip, spec, model.nq)
    q0 = track.qpos(0.0, anchor_xy=(5.0, -2.0))
    np.testing.assert_allclose(q0[:2], [5.0, -2.0])
    assert q0[2] == pytest.approx(0.8814)
    q_half = track.qpos(0.5, anchor_xy=(100.0, 100.0))  # the anchor is read only when a play-through starts
    np.testing.assert_allclose(q_half[:2], [5.0 + 0.3, -2.0], atol=1e-9)
    q_held = track.qpos(1.0 + 0.5 * HOLD_SECONDS, anchor_xy=(100.0, 100.0))
    np.testing.assert_allclose(q_held[:2], [5.6, -2.0], atol=1e-9)  # holds the last frame
    q_again = track.qpos(1.0 + HOLD_SECONDS + 0.1, anchor_xy=(1.0, 1.0))  # second play-through: re-anchored
    np.testing.assert_allclose(q_again[:2], [1.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(track.qpos(1.0 + HOLD_SECONDS + 0.2, (9.0, 9.0))[:2], [1.06, 1.0], atol=1e-9)
    track.restart()  # shown again mid-clip: the ghost appears at the character, then moves on
    np.testing.assert_allclose(track.qpos(0.5, anchor_xy=(7.0, 7.0))[:2], [7.0, 7.0])
    np.testing.assert_allclose(track.qpos(0.6, anchor_xy=(0.0, 0.0))[:2], [7.06, 7.0], atol=1e-9)
    assert track.locate(0.25) == (0, 0, pytest.approx(0.25))


def test_a_looping_clip_walks_on_without_restarting(spec_model):
    from dataclasses import replace

    from app.ghost import clip_track

    spec, model = spec_model
    clip = replace(rest_motion(frames=31, step=0.02), loop="wrap")
    track = clip_track(clip, spec, model.nq)
    assert track.endless
    x = [track.qpos(t, anchor_xy=(0.0, 0.0))[0] for t in (0.0, 1.5, 3.0)]
    assert x[0] < x[1] < x[2] and x[2] == pytest.approx(1.8, abs=1e-6)  # 0.6 m per cycle, carried forward


def test_prior_samples_play_in_turn(tmp_path, spec_model):
    from app.ghost import SAMPLES, sample_track
    from core.diffusion.checkpoint import load_prior

    spec, model = spec_model
    prior = load_prior(tiny_prior(tmp_path))
    track = sample_track(prior, prior.eps_fn("happy", 2.0), spec, model.nq, seed=3)
    assert len(track.motions) == SAMPLES and all(m.num_frames == prior.window for m in track.motions)
    seg1, k1, _ = track.locate(0.1)
    seg2, k2, _ = track.locate(track.motions[0].duration + 0.6)
    assert (k1, k2) == (0, 1) and seg2 == seg1 + 1
    q = np.stack([track.qpos(t, anchor_xy=(0.0, 0.0)) for t in np.linspace(0, 4, 40)])
    assert np.isfinite(q).all() and q.shape == (40, model.nq)
    other = sample_track(prior, prior.eps_fn("happy", 2.0), spec, model.nq, seed=4)
    assert not np.allclose(other.motions[0].joint_rot, track.motions[0].joint_rot), "a new seed, new samples"


def test_a_prior_for_another_character_is_refused(tmp_path, spec_model):
    from dataclasses import replace

    from app.ghost import sample_track
    from core.diffusion.checkpoint import load_prior
    from core.errors import SMPError

    spec, model = spec_model
    prior = load_prior(tiny_prior(tmp_path))
    prior.layout = replace(prior.layout, character_id="robot")
    with pytest.raises(SMPError, match="robot"):
        sample_track(prior, prior.eps_fn(None), spec, model.nq)


def test_dataset_clips_are_listed_without_loading_and_loaded_when_picked(tmp_path, spec_model):
    from app.ghost import dataset_clip, dataset_entries
    from core.errors import SMPError
    from core.motion.storage import save_motion

    spec, _ = spec_model
    save_motion(rest_motion(frames=31, step=0.03, name="slide"), tmp_path / "slide.npz")
    save_motion(rest_motion(frames=16, name="stand"), tmp_path / "stand.npz")
    ds = tmp_path / "set.toml"
    ds.write_text('[[clips]]\nfile = "slide.npz"\nmirror = true\n[[clips]]\nfile = "stand.npz"\nname = "still"\n')
    entries = dataset_entries(ds)
    assert [(e.label, e.index) for e in entries] == [("slide", 0), ("still", 2)]  # the mirror comes between
    m = dataset_clip(ds, entries[1], spec)
    assert m.name == "still" and m.num_frames == 16
    assert dataset_clip(ds, entries[0], spec).root_pos[-1, 0] == pytest.approx(0.9)
    with pytest.raises(SMPError, match="gone.toml does not exist"):
        dataset_entries(tmp_path / "gone.toml")


# --- drawing (GL) --------------------------------------------------------------------------------

def _mask(img: np.ndarray, background: np.ndarray) -> np.ndarray:
    return np.abs(img.astype(int) - background.astype(int)).sum(axis=-1) > 40


@pytest.mark.gl
def test_the_ghost_is_drawn_where_mujoco_draws_the_same_pose(qtbot, spec_model):
    """Camera matrices and depth convention agree with MuJoCo: an opaque ghost in the pose MuJoCo
    drew covers the same pixels, and a translucent ghost beside the character changes the picture."""
    from viewers.offscreen import scene_model

    model = scene_model(spec_model[0])
    model.light_active[:] = 0  # the key light follows the character: moving it away would relight the floor
    v = shown_view(qtbot, model)
    v.set_tracking(False)  # a fixed camera: moving the character must not move the view
    v.camera.lookat[:] = (0.0, 0.0, 0.9)
    home, away = model.qpos0.copy(), model.qpos0.copy()
    away[0] += 60.0  # the character far out of view
    v.set_state(home)
    mujoco_char = v.grab_rgb()
    v.set_state(away)
    empty = v.grab_rgb()
    v.set_ghost(home, rgba=(0.1, 0.9, 0.1, 1.0))
    ghost_only = v.grab_rgb()
    assert v.ghost_backend == "moderngl"
    a, b = _mask(mujoco_char, empty), _mask(ghost_only, empty)
    assert a.sum() > 500
    iou = (a & b).sum() / (a | b).sum()
    assert iou > 0.85, f"the ghost's silhouette overlaps MuJoCo's by only IoU {iou:.2f}"
    green = ghost_only[b]
    assert (green[:, 1].astype(int) - green[:, 0] > 60).mean() > 0.8, "the ghost is not in its colour"

    # Translucent, beside the character: the character stays, new pixels appear, and the floor shows through.
    v.set_state(home)
    beside = home.copy()
    beside[1] += 0.7
    v.set_ghost(beside)
    with_ghost = v.grab_rgb()
    c = _mask(with_ghost, mujoco_char)
    assert c.sum() > 300, "the ghost changed too few pixels"
    assert not (c & a).sum() > 0.2 * a.sum(), "the ghost beside the character painted over it"
    v.set_ghost(None)
    np.testing.assert_array_equal(v.grab_rgb(), mujoco_char)

    # Behind the character (seen from the camera) the ghost is hidden where the character is in front.
    cam_dir = np.array([np.cos(np.radians(v.camera.azimuth)), np.sin(np.radians(v.camera.azimuth))])
    behind = home.copy()
    behind[:2] += 0.5 * cam_dir  # MuJoCo looks along the azimuth: further from the camera
    v.set_ghost(behind, rgba=(0.1, 0.9, 0.1, 1.0))
    img = v.grab_rgb()
    greenish = (img[..., 1].astype(int) - img[..., 0] > 60)
    assert not (greenish & a).sum() > 0.05 * a.sum(), "the ghost behind the character is drawn over it"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A tiny target_speed run whose config names a motion dataset of two generated clips."""
    from core.motion.storage import save_motion

    root = tmp_path_factory.mktemp("ghost_runs")
    prior = tiny_prior(root)
    save_motion(rest_motion(frames=31, step=0.03, name="slide"), root / "slide.npz")
    save_motion(rest_motion(frames=16, name="stand"), root / "stand.npz")
    ds = root / "two_clips.toml"
    ds.write_text('name = "two"\n[[clips]]\nfile = "slide.npz"\n[[clips]]\nfile = "stand.npz"\n')
    run = tiny_run(root, prior, name="with_dataset", motion_dataset=str(ds))
    return run, prior


@pytest.mark.gl
def test_studio_ghost_of_a_pinned_clip_follows_playback_time(qtbot, studio):
    w = studio
    view_menu = w.menuBar().actions()[2].menu()
    texts = [a.text() for a in view_menu.actions()]
    assert "Ghost" in texts and "Ghost shows" in texts and "Task markers" in texts
    with qtbot.waitExposed(w):
        w.show()
    w.ghost.toggle_action.trigger()  # nothing loaded: a message, no ghost
    assert not w.ghost.toggle_action.isChecked() and "No ghost to show" in w.last_error
    dismiss_messages(w)

    w.play_motion(rest_motion(frames=61, step=0.02, name="slide"))
    assert w.ghost.pin_clip()
    w.play_motion(rest_motion(frames=31, name="stand"))  # the character now stands; the ghost slides on
    assert w.ghost.toggle_action.isChecked() and w.ghost.track.label == "slide"
    qtbot.waitUntil(lambda: w.player.time > 0.5, timeout=5000)
    w.toggle_play()
    g = w.view.ghost_qpos()
    assert g is not None
    assert g[0] - w.player.qpos()[0] == pytest.approx(0.02 * 30 * w.player.time, abs=0.05)
    frame = w.view.grab_rgb()
    w.ghost.toggle_action.trigger()  # G off
    assert w.view.ghost_qpos() is None
    assert np.abs(w.view.grab_rgb().astype(int) - frame.astype(int)).mean() > 0.05, "hiding the ghost changed nothing"
    w.ghost.toggle_action.trigger()
    assert w.view.ghost_qpos() is not None


@pytest.mark.gl
def test_studio_ghost_of_the_runs_reference_clip_and_of_prior_samples(qtbot, studio, runs, monkeypatch):
    run, prior = runs
    w = studio
    with qtbot.waitExposed(w):
        w.show()
    assert not w.ghost.reference_menu.isEnabled()
    assert w.play_checkpoint(str(run / "checkpoints" / "iter_000002.safetensors"))
    names = [a.text() for a in w.ghost.reference_menu.actions()]
    assert names == ["slide", "stand"] and w.ghost.reference_menu.isEnabled()
    w.ghost.toggle_action.trigger()  # default with a policy: the run's first reference clip
    qtbot.waitUntil(lambda: w.ghost.track is not None, timeout=30000)  # loaded in the background
    assert w.ghost.track.label == "slide"
    qtbot.waitUntil(lambda: w.policy.steps >= 6, timeout=20000)
    w.toggle_play()
    g = w.view.ghost_qpos()
    assert g is not None and np.isfinite(g).all()
    t = w.policy.episode_steps / 30.0
    # The ghost started above the character's start and slid on with the clip's time.
    start = w.policy.env.model.qpos0[:2]
    assert g[0] == pytest.approx(start[0] + 0.03 * 30 * min(t, 1.0), abs=0.02)

    w.ghost.reference_menu.actions()[1].trigger()
    qtbot.waitUntil(lambda: w.ghost.track.label == "stand", timeout=30000)

    import threading

    import app.ghost_control as ghost_control

    made_on = []
    sample_track = ghost_control.sample_track

    def noted(*a, **kw):
        made_on.append(threading.get_ident())
        return sample_track(*a, **kw)

    monkeypatch.setattr(ghost_control, "sample_track", noted)
    assert w.ghost.sample()  # samples of the run's own prior and recipe, drawn in the background
    assert w.ghost.track.label == "stand" and w.ghost.work.busy
    assert not w.ghost.sample(), "one draw at a time"
    qtbot.waitUntil(lambda: "prior" in w.ghost.track.label, timeout=30000)
    assert made_on and threading.get_ident() not in made_on, "the prior was sampled on the GUI thread"
    assert len(w.ghost.track.motions) > 1
    w.step(1)
    assert np.isfinite(w.view.ghost_qpos()).all()
    w.stop_policy()
    assert not w.ghost.reference_menu.isEnabled()

    # Without a policy the samples come from the prior editor's recipe.
    assert w.prior_editor.set_prior(str(prior))
    assert w.ghost.sample()
    qtbot.waitUntil(lambda: w.ghost.track.label == f"samples of {prior.name}", timeout=30000)
    w.prior_editor.prior_edit.setText("")
    assert not w.ghost.sample() and "Cannot sample a prior" in w.last_error and "'prior'" in w.last_error
    dismiss_messages(w)


@pytest.mark.gl
def test_a_ghost_turned_off_while_it_is_prepared_stays_off(qtbot, studio, runs, monkeypatch):
    """G starts loading the run's reference clip in the background; G again before it is ready turns
    the ghost off, and the clip that arrives later must not turn it back on (it shows on the next G)."""
    import threading

    import app.ghost_control as ghost_control

    run, _prior = runs
    w = studio
    with qtbot.waitExposed(w):
        w.show()
    assert w.play_checkpoint(str(run / "checkpoints" / "iter_000002.safetensors"))
    gate = threading.Event()
    dataset_clip = ghost_control.dataset_clip

    def held(*a, **kw):
        gate.wait(30)
        return dataset_clip(*a, **kw)

    monkeypatch.setattr(ghost_control, "dataset_clip", held)
    w.ghost.toggle_action.trigger()  # G: the run's first reference clip, being loaded
    assert w.ghost.work.busy and w.ghost.toggle_action.isChecked()
    w.ghost.toggle_action.trigger()  # G again before it is ready: off
    assert not w.ghost.toggle_action.isChecked()
    gate.set()
    qtbot.waitUntil(lambda: not w.ghost.work.busy, timeout=30000)
    w.step(1)
    assert not w.ghost.toggle_action.isChecked() and not w.ghost.shown(), "the ghost came back on by itself"
    assert w.view.ghost_qpos() is None
    w.ghost.toggle_action.trigger()  # on again: the clip prepared meanwhile shows at once
    assert w.ghost.shown() and w.ghost.track.label == "slide"
    w.stop_policy()
