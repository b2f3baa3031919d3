"""The viewers: offscreen rendering of clips (frames, video, contact sheet) and the Qt motion window.

Offscreen tests need a GL context from MuJoCo (EGL headless, or GLFW on a display); the
window tests need an X display (``gl`` marker). Images are checked for content, not pixels:
non-blank, the character's warm colours present (neither the grey floor nor the blue sky has
red well above blue), and frames at different times differ.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import in_ci
from studio_helpers import rest_motion

WALK = "motions/deepmimic/motions/humanoid3d_walk.txt"
RUN = "motions/deepmimic/motions/humanoid3d_run.txt"


# --- helpers ------------------------------------------------------------------------------------

def character_fraction(img: np.ndarray) -> float:
    """Share of pixels in the character's trunk/right-limb colours (red well above blue)."""
    rgb = img[..., :3].astype(int)
    return float(((rgb[..., 0] - rgb[..., 2]) > 60).mean())


def assert_shows_character(img: np.ndarray, min_fraction: float = 0.003) -> None:
    assert img.ndim == 3 and img.shape[2] >= 3
    assert float(img[..., :3].std()) > 15.0, "image is (nearly) uniform"
    frac = character_fraction(img)
    assert frac > min_fraction, f"too few character pixels ({frac:.4f}); is the character in view?"


def load_png(path: Path) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"))


def qimage_to_array(qimg) -> np.ndarray:
    from PySide6.QtGui import QImage

    q = qimg.convertToFormat(QImage.Format.Format_RGB888)
    h, w, bpl = q.height(), q.width(), q.bytesPerLine()
    return np.frombuffer(q.constBits(), np.uint8).reshape(h, bpl)[:, :w * 3].reshape(h, w, 3).copy()


@pytest.fixture(scope="module")
def offscreen_gl():
    """MuJoCo's offscreen renderer works here (skip, or fail under CI, if no GL context can be made)."""
    from core.errors import SMPError
    from viewers.offscreen import ClipRenderer

    try:
        ClipRenderer(32, 32).close()
    except SMPError as exc:
        if in_ci():
            pytest.fail(f"offscreen GL unavailable under CI: {exc}", pytrace=False)
        pytest.skip(f"offscreen GL unavailable: {exc}")


@pytest.fixture(scope="module")
def walk(shared_data):
    from core.motion.loaders import load_any

    return load_any(shared_data / WALK)


# --- offscreen ----------------------------------------------------------------------------------

def test_rest_pose_renders_without_data(offscreen_gl, tmp_path):
    from viewers.offscreen import render_motion

    out = render_motion(rest_motion(), tmp_path / "rest", width=160, height=200, seconds=0.0)
    frames = sorted(out.glob("frame_*.png"))
    assert [f.name for f in frames] == ["frame_0000.png"]
    assert_shows_character(load_png(frames[0]))


def test_render_motion_to_folder(offscreen_gl, walk, tmp_path):
    from viewers.offscreen import render_motion

    out = render_motion(walk, tmp_path / "frames", width=160, height=120, fps=30, seconds=0.5)
    frames = sorted(out.glob("frame_*.png"))
    assert len(frames) == 16 and frames[0].name == "frame_0000.png"
    first, mid = load_png(frames[0]), load_png(frames[8])
    assert first.shape == (120, 160, 3)
    assert_shows_character(first)
    assert_shows_character(mid)
    assert np.abs(first.astype(int) - mid.astype(int)).mean() > 1.0, "the character did not move"


def test_render_motion_to_contact_sheet(offscreen_gl, walk, tmp_path):
    from viewers.offscreen import render_motion

    out = render_motion(walk, tmp_path / "sheet.png")
    assert out.is_file()
    img = load_png(out)
    assert img.shape[1] > 4 * img.shape[0], "one row of 8 frames should be much wider than tall"
    assert_shows_character(img)
    # Every one of the 8 cells shows the character.
    for cell in np.array_split(img, 8, axis=1):
        assert character_fraction(cell) > 0.003


def test_contact_sheet_rows(offscreen_gl, walk, shared_data, tmp_path):
    from core.motion.loaders import load_any
    from viewers.offscreen import contact_sheet

    run = load_any(shared_data / RUN)
    out = contact_sheet([("walk", walk), ("run", run)], tmp_path / "walk_run.png", frames_per_row=4,
                        cell_width=120, cell_height=160)
    img = load_png(out)
    top, bottom = np.array_split(img, 2, axis=0)
    assert_shows_character(top)
    assert_shows_character(bottom)
    # The row label is dark text on the light page above the first cell.
    assert (img[:25, :200] < 80).any()


def test_render_motion_to_mp4(offscreen_gl, walk, tmp_path):
    import imageio_ffmpeg

    from viewers.offscreen import render_motion

    out = render_motion(walk, tmp_path / "walk.mp4", width=160, height=120, fps=30, seconds=0.3)
    assert out.is_file() and out.stat().st_size > 1000
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(120, 160, 3) for f in reader]
    assert tuple(meta["size"]) == (160, 120)
    assert len(frames) == 10
    assert_shows_character(frames[0])


def test_render_motion_rejects_unknown_output(offscreen_gl, tmp_path):
    from core.errors import SMPError
    from viewers.offscreen import render_motion

    with pytest.raises(SMPError, match="folder, a .mp4 or a .png"):
        render_motion(rest_motion(), tmp_path / "clip.gif")
    with pytest.raises(ValueError, match="track"):
        render_motion(rest_motion(), tmp_path / "x", camera="overhead")


def test_scene_model_keeps_the_character_layout():
    import mujoco

    from core.character.humanoid import humanoid
    from viewers.offscreen import scene_model

    spec = humanoid()
    base = mujoco.MjModel.from_xml_path(str(spec.mjcf_path))
    m = scene_model(spec)
    assert (m.nq, m.nv, m.nbody, m.njnt) == (base.nq, base.nv, base.nbody, base.njnt)
    assert m.vis.global_.offwidth >= 1920


def test_lite_scene_is_a_cheaper_copy_and_leaves_the_model_alone():
    import mujoco

    from viewers.lite_scene import FLOOR_EXTENT, LiteScene
    from viewers.offscreen import SKY_BOTTOM, SKY_TOP, scene_model

    m = scene_model()
    floor = m.geom("floor").id
    tex = int(m.mat_texid[m.geom_matid[floor], mujoco.mjtTextureRole.mjTEXROLE_RGB])
    lite = LiteScene(m)
    c = lite.model
    assert c is not m and (c.nq, c.nbody, c.ngeom) == (m.nq, m.nbody, m.ngeom)
    assert (m.geom_size[floor, :2] == 0).all() and m.tex_width[tex] == 512  # the model keeps its own look
    assert lite.floors == [floor] and lite.textures == [tex]
    half = c.geom_size[floor, :2]  # finite, in whole checker periods (2 m at texrepeat 1): the squares stay put
    assert (half >= FLOOR_EXTENT * m.stat.extent).all() and np.allclose(np.round(half / 2.0) * 2.0, half)
    assert (c.tex_width[tex], c.tex_height[tex]) == (2, 2)
    adr = int(c.tex_adr[tex])
    assert set(map(tuple, c.tex_data[adr:adr + 12].reshape(4, 3))) == {(209, 214, 219), (178, 183, 191)}
    assert np.allclose(c.vis.rgba.fog[:3], m.vis.rgba.haze[:3])  # the floor fades into the painted haze
    up, level = lite.sky.lookup(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
    assert np.allclose(up, SKY_TOP, atol=0.01)  # the skybox's colours, as GL samples its cube map
    assert np.all(up < level) and np.all(level < np.array(SKY_BOTTOM) + 0.01)

    bare = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
    assert LiteScene(bare).model is bare  # nothing to make cheaper: no copy


def render_frames(requests) -> list:
    """(frame, the model it was drawn from) for each request, from one SceneRenderer on its own thread."""
    import threading

    from viewers.frame_renderer import SceneRenderer

    out, failed = [], []

    def run():
        r = SceneRenderer()
        try:
            for req in requests:
                frame = r.render(req)
                out.append((frame, r.drawing_model))
        except Exception as exc:  # reported on the test's thread
            failed.append(exc)
        finally:
            r.close()

    t = threading.Thread(target=run)
    t.start()
    t.join(120)
    if failed:
        raise failed[0]
    if out and out[0][0].error:
        if in_ci():
            pytest.fail(f"the viewer's renderer cannot draw under CI: {out[0][0].error}", pytrace=False)
        pytest.skip(f"the viewer's renderer cannot draw here: {out[0][0].error}")
    return out


def test_lite_scene_is_drawn_on_software_gl_and_looks_like_the_full_one():
    import mujoco

    from viewers.frame_renderer import FrameRequest
    from viewers.offscreen import TRACK, scene_model

    m = scene_model()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    far = d.subtree_com[1] + np.array([37.3, -13.1, 0.0])  # away from the character: the floor follows

    def req(lite, lookat=d.subtree_com[1]):
        return FrameRequest(0, m, m.qpos0.copy(), TRACK.camera(lookat), mujoco.MjvOption(), 480, 270, lite=lite)

    (auto, auto_model), (full, full_model), (lite, lite_model), (full_far, _), (lite_far, _) = render_frames(
        [req(None), req(False), req(True), req(False, far), req(True, far)])
    assert full_model is m and lite_model is not m  # False draws the model itself; True its lite copy
    software = any(s in auto.gl_info.lower() for s in ("llvmpipe", "softpipe", "swrast", "software"))
    assert (auto_model is lite_model) == software, auto.gl_info  # None: lite on software GL only
    assert_shows_character(lite.rgb())
    assert lite.rgb()[:20].mean() > 150, "no sky painted where the skybox pass was"
    for a, b in ((full, lite), (full_far, lite_far)):
        near = slice(170, 270)  # the floor in front of the camera: the same squares in the same places
        assert np.abs(a.rgb()[near].astype(int) - b.rgb()[near].astype(int)).mean() < 3.0
        assert np.abs(a.rgb()[:30].astype(int) - b.rgb()[:30].astype(int)).mean() < 3.0  # the sky's colours


# --- the window -----------------------------------------------------------------------------------

def test_clip_player_clock(walk):
    pytest.importorskip("PySide6")
    from app.motion_window import SLOW_SPEED, ClipPlayer
    from core.character.humanoid import humanoid
    from viewers.offscreen import scene_model

    nq = scene_model().nq
    p = ClipPlayer(walk, humanoid(), nq=nq, rest_qpos=np.zeros(nq))
    assert p.playing and p.time == 0.0
    p.advance(0.5)
    assert p.time == pytest.approx(0.5)
    p.slow = True
    p.advance(0.4)
    assert p.time == pytest.approx(0.5 + 0.4 * SLOW_SPEED)
    p.step(1)
    assert not p.playing and p.time == pytest.approx(0.6 + walk.dt)
    p.seek_phase(0.5)
    assert p.phase() == pytest.approx(0.5)
    assert p.qpos().shape == (nq,)
    p.reset()
    assert p.time == 0.0


@pytest.mark.gl
def test_motion_window_plays_walk(qtbot, walk):
    from app.motion_window import MotionWindow

    w = MotionWindow(walk)
    qtbot.addWidget(w)
    w.resize(640, 420)
    with qtbot.waitExposed(w):
        w.show()
    qtbot.wait(500)
    a = qimage_to_array(w.view.grabFramebuffer())
    qtbot.wait(300)
    b = qimage_to_array(w.view.grabFramebuffer())
    assert w.view.gl_info.strip(" |"), "GL was never initialised"
    assert w.player.time > 0.3, "the clip did not advance in real time"
    assert_shows_character(a)
    assert_shows_character(b)
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 0.5, "two frames 0.3 s apart are the same"

    # Pause, step, reset.
    w.toggle_play()
    assert not w.player.playing
    t = w.player.time
    w.step(1)
    assert w.player.time == pytest.approx(t + walk.dt)
    w.reset()
    assert w.player.time == 0.0


@pytest.mark.gl
def test_view_camera_controls(qtbot):
    from PySide6.QtCore import QEvent, QPoint, QPointF, Qt
    from PySide6.QtGui import QMouseEvent, QWheelEvent
    from PySide6.QtWidgets import QApplication

    from viewers.mujoco_view import MujocoView
    from viewers.offscreen import scene_model

    v = MujocoView()
    qtbot.addWidget(v)
    v.set_model(scene_model())
    v.resize(320, 240)
    with qtbot.waitExposed(v):
        v.show()
    assert v.is_tracking()

    def mouse(kind, pos, button, buttons):
        ev = QMouseEvent(kind, QPointF(*pos), QPointF(v.mapToGlobal(QPoint(*pos))), button, buttons,
                         Qt.KeyboardModifier.NoModifier)
        QApplication.sendEvent(v, ev)

    az = v.camera.azimuth
    mouse(QEvent.Type.MouseButtonPress, (100, 100), Qt.MouseButton.LeftButton, Qt.MouseButton.LeftButton)
    mouse(QEvent.Type.MouseMove, (160, 100), Qt.MouseButton.NoButton, Qt.MouseButton.LeftButton)
    assert v.camera.azimuth != pytest.approx(az), "left drag should orbit"
    assert v.is_tracking()

    dist = v.camera.distance
    wheel = QWheelEvent(QPointF(100, 100), QPointF(v.mapToGlobal(QPoint(100, 100))), QPoint(0, 0), QPoint(0, 120),
                        Qt.MouseButton.NoButton, Qt.KeyboardModifier.NoModifier, Qt.ScrollPhase.NoScrollPhase, False)
    QApplication.sendEvent(v, wheel)
    assert v.camera.distance < dist, "wheel up should zoom in"

    seen = []
    v.tracking_changed.connect(seen.append)
    mouse(QEvent.Type.MouseButtonPress, (100, 100), Qt.MouseButton.RightButton, Qt.MouseButton.RightButton)
    mouse(QEvent.Type.MouseMove, (130, 120), Qt.MouseButton.NoButton, Qt.MouseButton.RightButton)
    assert not v.is_tracking() and seen == [False], "panning leaves the tracking camera"
    v.reset_camera()
    assert v.is_tracking()
    img = qimage_to_array(v.grabFramebuffer())
    assert_shows_character(img)


@pytest.mark.gl
def test_window_without_motion_shows_standing_humanoid(qtbot):
    from app.motion_window import NO_MOTION_HELP, MotionWindow

    w = MotionWindow(None, message=NO_MOTION_HELP)
    qtbot.addWidget(w)
    w.resize(480, 360)
    with qtbot.waitExposed(w):
        w.show()
    assert "SMP_DATA_DIR" in w.statusBar().currentMessage()
    assert not w.player.playing and not w.timer.isActive()
    w.toggle_play()  # nothing to play: stays still, does not raise
    assert_shows_character(qimage_to_array(w.view.grabFramebuffer()))


@pytest.mark.gl
def test_motion_window_keys(qtbot, walk):
    from PySide6.QtCore import Qt

    from app.motion_window import MotionWindow

    w = MotionWindow(walk)
    qtbot.addWidget(w)
    w.show()
    w.activateWindow()
    qtbot.waitUntil(w.isActiveWindow, timeout=5000)
    assert w.player.playing
    qtbot.keyClick(w.view, Qt.Key.Key_Space)
    assert not w.player.playing
    t = w.player.time
    qtbot.keyClick(w.view, Qt.Key.Key_Right)
    assert w.player.time == pytest.approx(t + walk.dt)
    qtbot.keyClick(w.view, Qt.Key.Key_S)
    assert w.player.slow and w.slow_box.isChecked()
    qtbot.keyClick(w.view, Qt.Key.Key_T)
    assert not w.view.is_tracking() and not w.track_box.isChecked()
    qtbot.keyClick(w.view, Qt.Key.Key_R)
    assert w.player.time == 0.0
