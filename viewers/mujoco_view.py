"""A Qt widget that shows a MuJoCo model drawn by MuJoCo's own renderer on a worker thread.

Architecture: ``MujocoView`` is handed a model once (``set_model``) and a state every frame
(``set_state(qpos)``); it never steps physics and never owns the simulation. Callers decorate a
frame through ``set_ghost`` (a translucent second pose, drawn with moderngl by
``viewers.ghost``), ``set_geom_rgba`` (per-geom colours, e.g. heat) and ``add_overlay`` (a
callback that appends geoms to a scene: task markers, targets). The view turns its state into a
``FrameRequest`` snapshot (overlays run here, on the GUI thread, into a small staging scene whose
geoms travel in the request) and hands it to a ``viewers.render_thread.RenderThread``, which
owns the GL context, draws the frame (ghost included) and reads it back. The finished frame comes
back as a queued signal and ``paintEvent`` only draws the image (QPainter, no GL), so the GUI
thread never rasterizes: on software GL a frame costs 20-80 ms of CPU, which used to be an
event-loop stall each frame.

Frames follow the state, not a clock: a change schedules one request (changes within one pass of
the event loop share it; a request not yet started is replaced by a newer one), and nothing is
drawn while nothing changes. While frames follow each other the image may be rendered smaller and
scaled up to keep to a frame-time budget (``viewers.render_scale``); when the picture holds still
for ``SETTLE_MS`` one full-size frame replaces it. ``grab_rgb`` always renders a full-size frame of
the current state and waits for it (screenshots, recordings, tests).

GL (see DESIGN.md, "Rendering pitfalls seen here"): the worker's context is headless EGL (OSMesa
where EGL is missing), so no Qt GL surface exists; MSAA and shadows are off on software GL unless
asked for, and the floor and sky are viewers.lite_scene's cheaper ones there.
"""
from __future__ import annotations

import copy
import time
import weakref
from collections import deque
from typing import Callable

from viewers.offscreen import TRACK  # first: it picks MuJoCo's GL platform before mujoco is imported
from viewers.frame_renderer import SOFTWARE_RENDERERS, Frame, FrameRequest  # noqa: E402
from viewers.ghost import GHOST_RGBA  # noqa: E402
from viewers.render_scale import RenderScale  # noqa: E402
from viewers.render_thread import RenderThread  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PySide6.QtCore import QMetaMethod, QPointF, QRect, Qt, QTimer, Signal  # noqa: E402
from PySide6.QtGui import QColor, QImage, QMouseEvent, QPainter, QSurfaceFormat, QWheelEvent  # noqa: E402
from PySide6.QtWidgets import QWidget  # noqa: E402

from core.errors import SMPError  # noqa: E402

Overlay = Callable[[mujoco.MjvScene], None]

SETTLE_MS = 150  # a reduced frame is redrawn at full size once the picture held still this long
MAX_DECOR = 200  # geoms the overlays may add per frame
BACKGROUND = QColor(51, 56, 64)


def gl_format() -> QSurfaceFormat:
    """A surface format MuJoCo's renderer can use in a Qt GL surface: GL 2.1, no profile (= compatibility).

    The viewer no longer draws through Qt's GL; this stays for other Qt GL surfaces in the process.
    """
    fmt = QSurfaceFormat()
    fmt.setRenderableType(QSurfaceFormat.RenderableType.OpenGL)
    fmt.setVersion(2, 1)
    fmt.setProfile(QSurfaceFormat.OpenGLContextProfile.NoProfile)
    fmt.setDepthBufferSize(24)
    fmt.setStencilBufferSize(8)
    fmt.setSwapInterval(1)
    return fmt


def configure_gl_format() -> QSurfaceFormat:
    """Make :func:`gl_format` Qt's default. Call before the QApplication is created.

    Asking for 3.3 or 4.5 "compatibility" gives a core context on Mesa, in which MuJoCo's
    renderer fails; 2.1 with no profile gives the newest compatibility context.
    """
    fmt = gl_format()
    QSurfaceFormat.setDefaultFormat(fmt)
    return fmt


class MujocoView(QWidget):
    """Shows a MuJoCo model in the pose it is handed; orbit, pan, zoom and a tracking camera.

    Mouse: left drag orbits (shift: about the view axis), right drag pans (shift: forward),
    the wheel zooms. Panning leaves the tracking camera for a free one.
    """

    tracking_changed = Signal(bool)
    frame_drawn = Signal(float)  # a frame arrived from the render thread: milliseconds it took to draw
    frame_shown = Signal()  # a new frame was painted on screen
    _frame_arrived = Signal(object)  # from the render thread, queued to the GUI thread

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setMinimumSize(160, 120)
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent)  # every pixel is painted: no erase first
        self._model: mujoco.MjModel | None = None
        self._data: mujoco.MjData | None = None
        self._ghost_qpos: np.ndarray | None = None
        self._ghost_rgba = np.array(GHOST_RGBA, dtype=np.float32)
        self._geom_rgba: np.ndarray | None = None
        self._overlays: list[Overlay] = []
        self._stage: mujoco.MjvScene | None = None  # overlays draw here; its geoms travel in the request
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._track_body = 1
        self._tracking = True
        self._shadows: bool | None = None  # None: on for hardware GL, off for software GL
        self._samples: int | None = None  # MSAA; None: off for software GL, the model's otherwise
        self._lite: bool | None = None  # viewers.lite_scene's floor and sky; None: on for software GL only
        self._gl_info = ""
        self._ghost_error = ""
        self._error = ""
        self._last_mouse = QPointF()
        self._seq = 0  # numbers the state; bumped by every change
        self._shown: Frame | None = None
        self._image: QImage | None = None
        self._painted: Frame | None = None
        self._fixed_scale: float | None = None  # None: adaptive (RenderScale)
        self._scale = RenderScale()
        self._last_submit = -1.0
        self._dirty = False
        self._paint_times: deque[float] = deque(maxlen=240)
        self._render_ms: deque[float] = deque(maxlen=120)
        self._thread: RenderThread | None = None
        self._submit_timer = QTimer(self)
        self._submit_timer.setSingleShot(True)
        self._submit_timer.setInterval(0)
        self._submit_timer.timeout.connect(lambda: self._submit(refine=False))
        self._settle_timer = QTimer(self)
        self._settle_timer.setSingleShot(True)
        self._settle_timer.setInterval(SETTLE_MS)
        self._settle_timer.timeout.connect(lambda: self._submit(refine=True))
        self._frame_arrived.connect(self._on_frame, Qt.ConnectionType.QueuedConnection)
        # Per-frame signals are emitted only while something listens: PySide6 6.12.0 drops a
        # reference to True on every emit from Python, and Python 3.11 aborts when it runs out.
        self._drawn_meta = QMetaMethod.fromSignal(self.frame_drawn)
        self._shown_meta = QMetaMethod.fromSignal(self.frame_shown)

    # --- what to draw -----------------------------------------------------------------------
    def set_model(self, model: mujoco.MjModel, track_body: int | str = 1, max_geom: int = 2000) -> None:
        """Show ``model`` (in its ``qpos0`` until ``set_state`` is called)."""
        self._model = model
        self._data = mujoco.MjData(model)
        self._ghost_qpos = None
        self._geom_rgba = None
        self._stage = mujoco.MjvScene(model, maxgeom=MAX_DECOR)
        if isinstance(track_body, str):
            track_body = model.body(track_body).id
        self._track_body = int(track_body)
        self._forward()
        self.reset_camera()
        self._changed()

    def set_state(self, qpos: np.ndarray) -> None:
        """Show the model in pose ``qpos`` (copied; the caller keeps its own state)."""
        if self._data is None:
            raise RuntimeError("MujocoView.set_state called before set_model")
        self._data.qpos[:] = qpos
        self._forward()
        self._changed()

    def set_ghost(self, qpos: np.ndarray | None, rgba=GHOST_RGBA) -> None:
        """Also draw the model translucently in pose ``qpos`` (e.g. the reference clip); None hides it."""
        if qpos is None:
            self._ghost_qpos = None
        else:
            if self._model is None:
                raise RuntimeError("MujocoView.set_ghost called before set_model")
            self._ghost_qpos = np.array(qpos, dtype=float)
            self._ghost_rgba = np.asarray(rgba, dtype=np.float32)
        self._changed()

    def ghost_qpos(self) -> np.ndarray | None:
        """The ghost's pose, or None when no ghost is shown."""
        return None if self._ghost_qpos is None else self._ghost_qpos.copy()

    @property
    def ghost_backend(self) -> str:
        """How the ghost is drawn: "moderngl", or "mujoco (<why moderngl failed>)" after a fallback."""
        return f"mujoco ({self._ghost_error})" if self._ghost_error else "moderngl"

    def set_geom_rgba(self, rgba: np.ndarray | None) -> None:
        """Per-geom colours ``(ngeom, 4)`` of the main pose (NaN rows keep the model's colour); None clears."""
        self._geom_rgba = None if rgba is None else np.array(rgba, dtype=np.float32)
        self._changed()

    def add_overlay(self, fn: Overlay) -> None:
        """Call ``fn(scene)`` for each frame, on the GUI thread, to add markers (``mjv_initGeom``)."""
        self._overlays.append(fn)
        self._changed()

    def remove_overlay(self, fn: Overlay) -> None:
        if fn in self._overlays:
            self._overlays.remove(fn)
            self._changed()

    def request_frame(self) -> None:
        """Draw again (after changing ``camera`` or ``option`` in place, or to measure the frame rate)."""
        self._changed()

    def update(self, *args) -> None:
        """Repaint; with no arguments also draw a new frame (what callers of QOpenGLWidget.update meant)."""
        if not args:
            self._changed()
        super().update(*args)

    @property
    def option(self) -> mujoco.MjvOption:
        """MuJoCo's visualisation options (which groups, frames, contact points to draw)."""
        return self._opt

    # --- camera -----------------------------------------------------------------------------
    @property
    def camera(self) -> mujoco.MjvCamera:
        return self._cam

    def reset_camera(self) -> None:
        """Back to the side-front tracking view the offscreen renderer uses."""
        self._cam.azimuth, self._cam.elevation, self._cam.distance = TRACK.azimuth, TRACK.elevation, TRACK.distance
        if self._data is not None:
            self._cam.lookat[:] = self._data.subtree_com[self._track_body] if self._model.nbody > self._track_body \
                else self._data.xpos[0]
        self.set_tracking(True)

    def set_tracking(self, on: bool) -> None:
        """Follow the tracked body's centre of mass (MuJoCo's tracking camera) or stay put."""
        on = bool(on)
        if on:
            self._cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            self._cam.trackbodyid = self._track_body
            self._follow()
        else:
            self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            self._cam.trackbodyid = -1
        changed = on != self._tracking
        self._tracking = on
        if changed:
            self.tracking_changed.emit(on)
        self._changed()

    def is_tracking(self) -> bool:
        return self._tracking

    # --- rendering options and statistics ------------------------------------------------------
    def set_shadows(self, on: bool | None) -> None:
        """Shadows on/off; None chooses: off on software GL, where they cost about 4x."""
        self._shadows = on
        self._changed()

    def set_msaa(self, samples: int | None) -> None:
        """Multisampling of MuJoCo's buffer; None chooses: none on software GL (about 2.5x
        faster there: 30-50 vs 13 frames/s at 960x540 on llvmpipe), the model's setting otherwise."""
        self._samples = samples
        self._changed()

    def set_lite_scene(self, on: bool | None) -> None:
        """Draw a cheaper copy of the model (viewers.lite_scene: a finite floor with a 2x2 checker in fog,
        a painted sky); None chooses: on for software GL, where it takes a 960x540 frame from about
        20 to 12 ms, off otherwise. The model itself is not changed."""
        self._lite = on
        self._changed()

    def lite_scene_enabled(self) -> bool:
        if self._lite is not None:
            return self._lite
        return self.is_software_gl()

    def set_render_scale(self, scale: float | None) -> None:
        """Linear size of frames drawn while the picture moves, relative to the widget; None
        (the default) adapts it to a 60 frames/s budget (at least half size). Still frames are full size."""
        if scale is not None and not 0.0 < scale <= 1.0:
            raise ValueError(f"render scale must be in (0, 1], got {scale}")
        self._fixed_scale = None if scale is None else float(scale)
        self._changed()

    def render_scale(self) -> float:
        """Linear scale of the frame on screen (1 = the widget's full size)."""
        f, (w, _) = self._shown, self._pixel_size()
        return 1.0 if f is None or f.pixels is None else f.width / max(1, w)

    def msaa_samples(self) -> int:
        if self._samples is not None:
            return int(self._samples)
        if self.is_software_gl() or self._model is None:
            return 0
        return int(self._model.vis.quality.offsamples)

    def shadows_enabled(self) -> bool:
        if self._shadows is not None:
            return self._shadows
        return not self.is_software_gl()

    def is_software_gl(self) -> bool:
        r = self._gl_info.lower()
        return any(s in r for s in SOFTWARE_RENDERERS)

    @property
    def gl_info(self) -> str:
        """The render thread's GL renderer and version (empty before its first frame)."""
        return self._gl_info

    @property
    def render_error(self) -> str:
        """Why no frame could be drawn ("" while frames arrive)."""
        return self._error

    def frames_per_second(self) -> float:
        """New frames painted per second over the last ~2 seconds (0 when idle)."""
        t = self._paint_times
        if len(t) < 2 or time.perf_counter() - t[-1] > 1.0:
            return 0.0
        k = next((i for i in range(len(t)) if t[-1] - t[i] < 2.0), 0)
        n = len(t) - 1 - k
        return n / (t[-1] - t[k]) if n > 0 and t[-1] > t[k] else 0.0

    def paint_milliseconds(self) -> float:
        """Mean time the render thread spent per frame over the last frames."""
        return float(np.mean(self._render_ms)) if self._render_ms else 0.0

    def grab_rgb(self, size: tuple[int, int] | None = None) -> np.ndarray:
        """The current state drawn now at full size, as an ``(H, W, 3)`` uint8 array (waits for it).

        ``size`` (width, height) scales it to that size, so a recording keeps its size when the
        window is resized.
        """
        return _rgb(self._render_now(), size)

    def snapshot(self) -> FrameRequest:
        """The current state as a full-size frame request, for ``render_rgb`` (GUI thread; a copy, cheap)."""
        if self._model is None:
            raise SMPError("the viewer has no model to draw")
        self._ensure_thread()
        return self._request(1.0)

    def render_rgb(self, request: FrameRequest, size: tuple[int, int] | None = None) -> np.ndarray:
        """``request`` (a ``snapshot``) drawn on the render thread, as ``grab_rgb`` returns it; waits.

        Safe from any thread (it touches no widget), so a recording draws its frames off the GUI thread.
        """
        thread = self._thread
        if thread is None:
            raise SMPError("the viewer's render thread is not running (take a snapshot first)")
        frame = thread.render_now(request)
        if frame.pixels is None:
            raise SMPError(f"the viewer cannot draw: {frame.error}")
        return _rgb(frame, size)

    def grabFramebuffer(self) -> QImage:  # noqa: N802 - QOpenGLWidget's name, which callers use
        """The current state drawn now at full size, as a QImage."""
        return _qimage(self._render_now()).copy()

    # --- frames -----------------------------------------------------------------------------------
    def _changed(self) -> None:
        self._seq += 1
        if self._model is not None and not self._submit_timer.isActive():
            self._submit_timer.start()

    def _ensure_thread(self) -> RenderThread:
        if self._thread is None:
            ref = weakref.ref(self)

            def deliver(frame: Frame) -> None:  # on the render thread: hand over to the GUI thread
                view = ref()
                if view is None:
                    return
                try:
                    view._frame_arrived.emit(frame)
                except (RuntimeError, TypeError):  # the widget is being destroyed: nobody to show it to
                    pass

            thread = self._thread = RenderThread(deliver)
            # Stop it when the widget goes, whichever goes first: the C++ object or the Python one.
            self.destroyed.connect(lambda *_: thread.stop())
            weakref.finalize(self, thread.stop)
        return self._thread

    def _request(self, scale: float) -> FrameRequest:
        w, h = self._pixel_size()
        full = scale >= 1.0
        if not full:
            w, h = max(16, int(round(w * scale))), max(16, int(round(h * scale)))
        return FrameRequest(
            seq=self._seq, model=self._model, qpos=self._data.qpos.copy(), camera=copy.copy(self._cam),
            option=copy.copy(self._opt), width=w, height=h,
            ghost_qpos=None if self._ghost_qpos is None else self._ghost_qpos.copy(), ghost_rgba=self._ghost_rgba,
            geom_rgba=self._geom_rgba, decor=self._decor(), shadows=self._shadows, samples=self._samples,
            full_size=full, lite=self._lite)

    def _decor(self) -> tuple:
        """The overlays' geoms of this moment, as copies that can cross to the render thread."""
        if not self._overlays:
            return ()
        scn = self._stage
        scn.ngeom = 0
        for fn in self._overlays:
            fn(scn)
        return tuple(copy.copy(scn.geoms[i]) for i in range(scn.ngeom))

    def _submit(self, refine: bool) -> None:
        """Hand the current state to the render thread (``refine``: a full-size redraw of a still picture)."""
        if self._model is None:
            return
        if not self.isVisible():
            self._dirty = True  # drawn when shown
            return
        now = time.perf_counter()
        if refine:
            f = self._shown
            if f is None or f.full_size or f.seq != self._seq:
                return
            scale = 1.0
        else:
            moving = now - self._last_submit < SETTLE_MS / 1000.0
            self._last_submit = now
            if self._fixed_scale is not None:
                scale = self._fixed_scale
            else:
                scale = self._scale.scale() if moving else 1.0
        self._dirty = False
        self._ensure_thread().submit(self._request(scale))

    def _render_now(self) -> Frame:
        if self._model is None:
            raise SMPError("the viewer has no model to draw")
        frame = self._ensure_thread().render_now(self._request(1.0))
        if frame.pixels is None:
            self._note(frame)
            raise SMPError(f"the viewer cannot draw: {frame.error}")
        self._on_frame(frame)
        return frame

    def _note(self, frame: Frame) -> None:
        if frame.gl_info:
            self._gl_info = frame.gl_info
        self._ghost_error = frame.ghost_error
        self._error = frame.error

    def _on_frame(self, frame: Frame) -> None:
        """A frame from the render thread (GUI thread): show it unless a newer one is already up."""
        self._note(frame)
        if frame.pixels is None:
            super().update()  # paints the reason
            return
        shown = self._shown
        if shown is not None and (frame.seq < shown.seq or (frame.seq == shown.seq and shown.full_size
                                                             and not frame.full_size)):
            return
        if frame is shown:
            return
        self._render_ms.append(frame.render_ms)
        w, _ = self._pixel_size()
        self._scale.observe(frame.width / max(1, w), frame.render_ms)
        self._shown = frame
        self._image = _qimage(frame)
        if self.isSignalConnected(self._drawn_meta):
            self.frame_drawn.emit(frame.render_ms)
        super().update()
        if not frame.full_size:
            self._settle_timer.start()  # restarted by each reduced frame: fires once things hold still

    # --- QWidget ----------------------------------------------------------------------------------
    def paintEvent(self, event) -> None:  # noqa: N802
        p = QPainter(self)
        img = self._image
        if img is None:
            p.fillRect(self.rect(), BACKGROUND)
            if self._error:
                p.setPen(QColor(230, 230, 230))
                p.drawText(self.rect().adjusted(12, 12, -12, -12), Qt.TextFlag.TextWordWrap,
                           f"The viewer cannot draw: {self._error}")
        else:
            target = QRect(0, 0, self.width(), self.height())
            w, h = self._pixel_size()
            if (img.width(), img.height()) == (w, h) and self.devicePixelRatioF() == 1.0:
                p.drawImage(0, 0, img)
            else:  # a reduced frame while the picture moves, or a frame of the size before a resize
                p.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform)
                p.drawImage(target, img)
        p.end()
        if self._shown is not None and self._shown is not self._painted:
            self._painted = self._shown
            self._paint_times.append(time.perf_counter())
            if self.isSignalConnected(self._shown_meta):
                self.frame_shown.emit()

    def showEvent(self, event) -> None:  # noqa: N802
        super().showEvent(event)
        if self._dirty or self._shown is None:
            self._changed()

    def resizeEvent(self, event) -> None:  # noqa: N802
        super().resizeEvent(event)
        self._changed()

    # --- mouse ----------------------------------------------------------------------------------
    def mousePressEvent(self, event: QMouseEvent) -> None:  # noqa: N802
        self._last_mouse = event.position()
        self.setFocus()
        event.accept()

    def mouseMoveEvent(self, event: QMouseEvent) -> None:  # noqa: N802
        if self._model is None:
            return
        pos = event.position()
        dx = (pos.x() - self._last_mouse.x()) / max(1, self.height())
        dy = (pos.y() - self._last_mouse.y()) / max(1, self.height())
        self._last_mouse = pos
        shift = bool(event.modifiers() & Qt.KeyboardModifier.ShiftModifier)
        buttons = event.buttons()
        A = mujoco.mjtMouse
        if buttons & Qt.MouseButton.LeftButton:
            action = A.mjMOUSE_ROTATE_H if shift else A.mjMOUSE_ROTATE_V
        elif buttons & (Qt.MouseButton.RightButton | Qt.MouseButton.MiddleButton):
            if self._tracking:
                self.set_tracking(False)
            action = A.mjMOUSE_MOVE_H if shift else A.mjMOUSE_MOVE_V
        else:
            return
        mujoco.mjv_moveCamera(self._model, action, dx, dy, self._cam)
        self._changed()
        event.accept()

    def wheelEvent(self, event: QWheelEvent) -> None:  # noqa: N802
        if self._model is None:
            return
        steps = event.angleDelta().y() / 120.0
        mujoco.mjv_moveCamera(self._model, mujoco.mjtMouse.mjMOUSE_ZOOM, 0.0, 0.05 * steps, self._cam)
        self._changed()
        event.accept()

    # --- internals ------------------------------------------------------------------------------
    def _forward(self) -> None:
        """Kinematics of the shown pose here too (microseconds): the camera follows its centre of mass."""
        mujoco.mj_kinematics(self._model, self._data)
        mujoco.mj_comPos(self._model, self._data)
        if self._tracking:
            self._follow()

    def _follow(self) -> None:
        # What MuJoCo's tracking camera does in mjv_updateScene (lookat = the body's subtree centre
        # of mass), mirrored here so the free camera starts where the tracking one was.
        if self._data is not None and self._model.nbody > self._track_body:
            self._cam.lookat[:] = self._data.subtree_com[self._track_body]

    def _pixel_size(self) -> tuple[int, int]:
        r = self.devicePixelRatioF()
        return max(1, int(round(self.width() * r))), max(1, int(round(self.height() * r)))


def _rgb(frame: Frame, size: tuple[int, int] | None) -> np.ndarray:
    """A frame's pixels as an ``(H, W, 3)`` uint8 array, scaled to ``size`` (width, height) if given."""
    rgb = frame.rgb()
    if size is not None and (frame.width, frame.height) != tuple(size):
        q = _qimage(frame).scaled(int(size[0]), int(size[1]), Qt.AspectRatioMode.IgnoreAspectRatio,
                                  Qt.TransformationMode.SmoothTransformation)
        q = q.convertToFormat(QImage.Format.Format_RGB888)
        h, w, bpl = q.height(), q.width(), q.bytesPerLine()
        rgb = np.frombuffer(q.constBits(), np.uint8).reshape(h, bpl)[:, :w * 3].reshape(h, w, 3).copy()
    return rgb


def _qimage(frame: Frame) -> QImage:
    """A QImage over the frame's pixels (which it does not copy: keep the frame while it is used)."""
    h, w = frame.pixels.shape[:2]
    return QImage(frame.pixels.data, w, h, 4 * w, QImage.Format.Format_RGB32)
