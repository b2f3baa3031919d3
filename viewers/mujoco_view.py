"""A Qt widget that draws a MuJoCo model with MuJoCo's own renderer.

Architecture: ``MujocoView`` is handed a model once (``set_model``) and a state every frame
(``set_state(qpos)``); it never steps physics and never owns the simulation. It keeps only
what drawing needs: a scratch ``MjData`` for forward kinematics of the pose it was handed,
the ``MjvScene``, the camera and MuJoCo's GL context. Callers decorate a frame through
``set_ghost`` (a translucent second pose, drawn with moderngl by ``viewers.ghost``),
``set_geom_rgba`` (per-geom colours, e.g. heat) and ``add_overlay`` (a callback that appends
geoms to the scene: task markers, targets).

GL path (see DESIGN.md, "Rendering pitfalls seen here"): MuJoCo's renderer needs a
compatibility-profile context, so the widget asks for GL 2.1 NoProfile (Mesa answers with
4.5 compatibility); ``configure_gl_format()`` makes that the default before QApplication
exists. MuJoCo draws to framebuffer 0 when told to draw to "the window", but a
QOpenGLWidget draws into its own FBO, so each frame is rendered into MuJoCo's offscreen
buffer, the MSAA buffer is resolved (``offFBO`` -> ``offFBO_r``) and the result is blitted
into ``defaultFramebufferObject()``. GL calls go through Qt's function resolvers, not
PyOpenGL, which ``MUJOCO_GL=egl`` would have switched to EGL in this process. The ghost is
drawn into MuJoCo's offscreen buffer after ``mjr_render`` (so it meets the scene's depth), then
moderngl's bindings are undone before MuJoCo's fixed-function renderer draws again. Where
moderngl cannot attach to the context (no GL 3.3), the ghost falls back to translucent MuJoCo
geoms and ``ghost_backend`` says so.
"""
from __future__ import annotations

import time
from collections import deque
from typing import Callable

from viewers.offscreen import TRACK  # first: it picks MuJoCo's GL platform before mujoco is imported
from viewers.ghost import GHOST_RGBA, GhostPainter, ghost_instances  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PySide6.QtCore import QPointF, Qt, Signal  # noqa: E402
from PySide6.QtGui import QImage, QMouseEvent, QSurfaceFormat, QWheelEvent  # noqa: E402
from PySide6.QtOpenGLWidgets import QOpenGLWidget  # noqa: E402

# GL enums used here (Qt's function objects take plain ints).
_GL_READ_FRAMEBUFFER = 0x8CA8
_GL_DRAW_FRAMEBUFFER = 0x8CA9
_GL_FRAMEBUFFER = 0x8D40
_GL_COLOR_BUFFER_BIT = 0x4000
_GL_DEPTH_BUFFER_BIT = 0x0100
_GL_NEAREST = 0x2600
_GL_RENDERER = 0x1F01
_GL_VERSION = 0x1F02
_GL_ARRAY_BUFFER = 0x8892
_GL_ELEMENT_ARRAY_BUFFER = 0x8893

SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "software", "lavapipe")

Overlay = Callable[[mujoco.MjvScene], None]


def gl_format() -> QSurfaceFormat:
    """The surface format MuJoCo's renderer needs: GL 2.1, no profile (= compatibility)."""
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


class MujocoView(QOpenGLWidget):
    """Draws a MuJoCo model in the pose it is handed; orbit, pan, zoom and a tracking camera.

    Mouse: left drag orbits (shift: about the view axis), right drag pans (shift: forward),
    the wheel zooms. Panning leaves the tracking camera for a free one.
    """

    tracking_changed = Signal(bool)
    frame_drawn = Signal(float)  # milliseconds spent in paintGL

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self.setFormat(gl_format())  # in case the default was not configured before QApplication
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setMinimumSize(160, 120)
        self._model: mujoco.MjModel | None = None
        self._data: mujoco.MjData | None = None
        self._ghost_data: mujoco.MjData | None = None
        self._ghost_rgba = np.array(GHOST_RGBA, dtype=np.float32)
        self._painter: GhostPainter | None = None
        self._painter_error = ""  # why moderngl could not draw here ("" while it can or was not tried)
        self._geom_rgba: np.ndarray | None = None
        self._overlays: list[Overlay] = []
        self._scene: mujoco.MjvScene | None = None
        self._ctx: mujoco.MjrContext | None = None
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._track_body = 1
        self._tracking = True
        self._shadows: bool | None = None  # None: on for hardware GL, off for software GL
        self._samples: int | None = None  # MSAA; None: off for software GL, the model's otherwise
        self._gl_renderer = ""
        self._gl_version = ""
        self._last_mouse = QPointF()
        self._paint_times: deque[float] = deque(maxlen=120)
        self._paint_ms: deque[float] = deque(maxlen=120)

    # --- what to draw -----------------------------------------------------------------------
    def set_model(self, model: mujoco.MjModel, track_body: int | str = 1, max_geom: int = 2000) -> None:
        """Show ``model`` (in its ``qpos0`` until ``set_state`` is called); rebuilds GL resources."""
        self._model = model
        self._data = mujoco.MjData(model)
        self._ghost_data = None
        self._geom_rgba = None
        self._scene = mujoco.MjvScene(model, maxgeom=max_geom)
        if isinstance(track_body, str):
            track_body = model.body(track_body).id
        self._track_body = int(track_body)
        self._forward(self._data)
        self.reset_camera()
        if self.context() is not None and self.context().isValid():
            self.makeCurrent()
            self._make_context()
            self.doneCurrent()
        self.update()

    def set_state(self, qpos: np.ndarray) -> None:
        """Show the model in pose ``qpos`` (copied; the caller keeps its own state)."""
        if self._data is None:
            raise RuntimeError("MujocoView.set_state called before set_model")
        self._data.qpos[:] = qpos
        self._forward(self._data)
        self.update()

    def set_ghost(self, qpos: np.ndarray | None, rgba=GHOST_RGBA) -> None:
        """Also draw the model translucently in pose ``qpos`` (e.g. the reference clip); None hides it."""
        if qpos is None:
            self._ghost_data = None
        else:
            if self._model is None:
                raise RuntimeError("MujocoView.set_ghost called before set_model")
            if self._ghost_data is None:
                self._ghost_data = mujoco.MjData(self._model)
            self._ghost_data.qpos[:] = qpos
            self._forward(self._ghost_data)
            self._ghost_rgba = np.asarray(rgba, dtype=np.float32)
        self.update()

    def ghost_qpos(self) -> np.ndarray | None:
        """The ghost's pose, or None when no ghost is shown."""
        return None if self._ghost_data is None else self._ghost_data.qpos.copy()

    @property
    def ghost_backend(self) -> str:
        """How the ghost is drawn: "moderngl", or "mujoco (<why moderngl failed>)" after a fallback."""
        return f"mujoco ({self._painter_error})" if self._painter_error else "moderngl"

    def set_geom_rgba(self, rgba: np.ndarray | None) -> None:
        """Per-geom colours ``(ngeom, 4)`` of the main pose (NaN rows keep the model's colour); None clears."""
        self._geom_rgba = None if rgba is None else np.asarray(rgba, dtype=np.float32)
        self.update()

    def add_overlay(self, fn: Overlay) -> None:
        """Call ``fn(scene)`` each frame after the model's geoms are in, to add markers (``mjv_initGeom``)."""
        self._overlays.append(fn)
        self.update()

    def remove_overlay(self, fn: Overlay) -> None:
        if fn in self._overlays:
            self._overlays.remove(fn)
            self.update()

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
        else:
            self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            self._cam.trackbodyid = -1
        changed = on != self._tracking
        self._tracking = on
        if changed:
            self.tracking_changed.emit(on)
        self.update()

    def is_tracking(self) -> bool:
        return self._tracking

    # --- rendering options and statistics ------------------------------------------------------
    def set_shadows(self, on: bool | None) -> None:
        """Shadows on/off; None chooses: off on software GL, where they cost about 4x."""
        self._shadows = on
        self.update()

    def set_msaa(self, samples: int | None) -> None:
        """Multisampling of MuJoCo's buffer; None chooses: none on software GL (about 2.5x
        faster there: 30-50 vs 13 frames/s at 960x540 on llvmpipe), the model's setting otherwise."""
        self._samples = samples
        if self._ctx is not None:
            self.makeCurrent()
            self._make_context()
            self.doneCurrent()
        self.update()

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
        r = self._gl_renderer.lower()
        return any(s in r for s in SOFTWARE_RENDERERS)

    @property
    def gl_info(self) -> str:
        """GL renderer and version strings (empty before the widget is first shown)."""
        return f"{self._gl_renderer} | {self._gl_version}"

    def frames_per_second(self) -> float:
        """Paints per second over the last ~2 seconds (0 when idle)."""
        t = self._paint_times
        if len(t) < 2 or time.perf_counter() - t[-1] > 1.0:
            return 0.0
        k = next((i for i in range(len(t)) if t[-1] - t[i] < 2.0), 0)
        n = len(t) - 1 - k
        return n / (t[-1] - t[k]) if n > 0 and t[-1] > t[k] else 0.0

    def paint_milliseconds(self) -> float:
        """Mean time spent in paintGL over the last frames."""
        return float(np.mean(self._paint_ms)) if self._paint_ms else 0.0

    def grab_rgb(self, size: tuple[int, int] | None = None) -> np.ndarray:
        """The frame as an ``(H, W, 3)`` uint8 array (renders it now; for recordings and tests).

        ``size`` (width, height) scales it to that size, so a recording keeps its size when the
        window is resized.
        """
        q = self.grabFramebuffer().convertToFormat(QImage.Format.Format_RGB888)
        if size is not None and (q.width(), q.height()) != tuple(size):
            q = q.scaled(int(size[0]), int(size[1]), Qt.AspectRatioMode.IgnoreAspectRatio,
                         Qt.TransformationMode.SmoothTransformation)
        h, w, bpl = q.height(), q.width(), q.bytesPerLine()
        return np.frombuffer(q.constBits(), np.uint8).reshape(h, bpl)[:, :w * 3].reshape(h, w, 3).copy()

    # --- QOpenGLWidget --------------------------------------------------------------------------
    def initializeGL(self) -> None:
        f = self.context().functions()
        self._gl_renderer = f.glGetString(_GL_RENDERER) or ""
        self._gl_version = f.glGetString(_GL_VERSION) or ""
        self.context().aboutToBeDestroyed.connect(self._free_context)
        self._painter_error = ""  # a new context may manage what the last could not
        if self._model is not None:
            self._make_context()

    def resizeGL(self, w: int, h: int) -> None:
        self._ensure_offscreen_size()

    def paintGL(self) -> None:
        t0 = time.perf_counter()
        f = self.context().functions()
        if self._ctx is None or self._model is None:
            f.glClearColor(0.2, 0.22, 0.25, 1.0)
            f.glClear(_GL_COLOR_BUFFER_BIT | _GL_DEPTH_BUFFER_BIT)
            return
        w, h = self._pixel_size()
        self._ensure_offscreen_size()
        m, scn = self._model, self._scene
        mujoco.mjv_updateScene(m, self._data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
        self._apply_geom_rgba(scn)
        painter = self._ghost_painter() if self._ghost_data is not None else None
        if self._ghost_data is not None and painter is None:
            n0 = scn.ngeom
            mujoco.mjv_addGeoms(m, self._ghost_data, self._opt, None, mujoco.mjtCatBit.mjCAT_DYNAMIC, scn)
            for i in range(n0, scn.ngeom):
                scn.geoms[i].rgba[:] = self._ghost_rgba
        for fn in self._overlays:
            fn(scn)
        shadows = self.shadows_enabled()
        scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = shadows

        ctx = self._ctx
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, ctx)
        mujoco.mjr_render(mujoco.MjrRect(0, 0, w, h), scn, ctx)
        if painter is not None:
            self._draw_ghost(painter, w, h)
        # Resolve MuJoCo's multisampled buffer, then copy into the widget's FBO.
        ef = self.context().extraFunctions()
        src = ctx.offFBO
        if ctx.offSamples > 0 and ctx.offFBO_r:
            ef.glBindFramebuffer(_GL_READ_FRAMEBUFFER, ctx.offFBO)
            ef.glBindFramebuffer(_GL_DRAW_FRAMEBUFFER, ctx.offFBO_r)
            ef.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, _GL_COLOR_BUFFER_BIT, _GL_NEAREST)
            src = ctx.offFBO_r
        ef.glBindFramebuffer(_GL_READ_FRAMEBUFFER, src)
        ef.glBindFramebuffer(_GL_DRAW_FRAMEBUFFER, self.defaultFramebufferObject())
        ef.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, _GL_COLOR_BUFFER_BIT, _GL_NEAREST)
        ef.glBindFramebuffer(_GL_FRAMEBUFFER, self.defaultFramebufferObject())
        # MuJoCo leaves alpha < 1 where it blends (the horizon haze); Qt composites the widget's
        # texture with that alpha and shows garbage through it, so make the frame opaque.
        f.glColorMask(False, False, False, True)
        f.glClearColor(0.0, 0.0, 0.0, 1.0)
        f.glClear(_GL_COLOR_BUFFER_BIT)
        f.glColorMask(True, True, True, True)
        now = time.perf_counter()
        self._paint_times.append(now)
        self._paint_ms.append(1000.0 * (now - t0))
        self.frame_drawn.emit(1000.0 * (now - t0))

    # --- mouse ----------------------------------------------------------------------------------
    def mousePressEvent(self, event: QMouseEvent) -> None:
        self._last_mouse = event.position()
        self.setFocus()
        event.accept()

    def mouseMoveEvent(self, event: QMouseEvent) -> None:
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
        self.update()
        event.accept()

    def wheelEvent(self, event: QWheelEvent) -> None:
        if self._model is None:
            return
        steps = event.angleDelta().y() / 120.0
        mujoco.mjv_moveCamera(self._model, mujoco.mjtMouse.mjMOUSE_ZOOM, 0.0, 0.05 * steps, self._cam)
        self.update()
        event.accept()

    # --- internals ------------------------------------------------------------------------------
    def _forward(self, data: mujoco.MjData) -> None:
        mujoco.mj_kinematics(self._model, data)
        mujoco.mj_comPos(self._model, data)  # subtree_com, which the tracking camera follows
        mujoco.mj_camlight(self._model, data)  # light positions and directions

    def _pixel_size(self) -> tuple[int, int]:
        r = self.devicePixelRatioF()
        return max(1, int(round(self.width() * r))), max(1, int(round(self.height() * r)))

    def _make_context(self) -> None:
        """Create MuJoCo's GL resources in Qt's current context (the caller made it current)."""
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None
        q = self._model.vis.quality
        model_samples = int(q.offsamples)
        q.offsamples = self.msaa_samples()  # MjrContext reads it; the model is left as it was
        try:
            self._ctx = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_100)
        finally:
            q.offsamples = model_samples
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ensure_offscreen_size()

    def _ensure_offscreen_size(self) -> None:
        ctx = self._ctx
        if ctx is None:
            return
        w, h = self._pixel_size()
        if w > ctx.offWidth or h > ctx.offHeight:
            mujoco.mjr_resizeOffscreen(max(w, ctx.offWidth), max(h, ctx.offHeight), ctx)

    def _free_context(self) -> None:
        """Free MuJoCo's and moderngl's GL resources while Qt's context still exists (aboutToBeDestroyed)."""
        if self._ctx is not None or self._painter is not None:
            ctx, self._ctx = self._ctx, None
            painter, self._painter = self._painter, None
            self.makeCurrent()
            if painter is not None:
                painter.release()
            if ctx is not None:
                ctx.free()
            self.doneCurrent()

    def _ghost_painter(self) -> GhostPainter | None:
        """The moderngl painter of this widget's context (made on first use); None after it failed."""
        if self._painter is None and not self._painter_error:
            try:
                self._painter = GhostPainter()
            except Exception as exc:  # e.g. a context older than GL 3.3: MuJoCo's geoms stand in
                self._painter_error = f"{type(exc).__name__}: {exc}"
        return self._painter

    def _draw_ghost(self, painter: GhostPainter, w: int, h: int) -> None:
        scn = self._scene
        cam = mujoco.mjv_averageCamera(scn.camera[0], scn.camera[1])  # what mjr_render drew with
        try:
            painter.draw(self._ctx.offFBO, w, h, cam, ghost_instances(self._model, self._ghost_data, self._ghost_rgba))
        except Exception as exc:  # from the next frame on, MuJoCo's translucent geoms stand in
            self._painter_error = f"{type(exc).__name__}: {exc}"
            self._painter = None
            painter.release()
        # Leave no shader program, vertex array or buffer bound for MuJoCo's fixed-function renderer.
        f, ef = self.context().functions(), self.context().extraFunctions()
        f.glUseProgram(0)
        ef.glBindVertexArray(0)
        f.glBindBuffer(_GL_ARRAY_BUFFER, 0)
        f.glBindBuffer(_GL_ELEMENT_ARRAY_BUFFER, 0)

    def _apply_geom_rgba(self, scn: mujoco.MjvScene) -> None:
        rgba = self._geom_rgba
        if rgba is None:
            return
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and 0 <= g.objid < len(rgba) and not np.isnan(rgba[g.objid, 0]):
                g.rgba[:] = rgba[g.objid]
