"""Draws one viewer frame of a MuJoCo scene into pixels, in a headless GL context of its own.

Architecture: no Qt. ``FrameRequest`` is a snapshot (frozen; arrays copied by the caller) of
everything one frame shows: the model, the character's ``qpos``, the ghost's pose and colour,
per-geom colours (heat), decor geoms made by overlays (task markers), the camera, MuJoCo's
visual options, the image size and quality. ``SceneRenderer`` owns a GL context (EGL, which
needs no window or display; OSMesa where EGL is missing), MuJoCo's ``MjrContext``, an
``MjvScene``, scratch ``MjData`` and the moderngl ghost painter. Everything GL in it must be
used from the one thread that called ``render`` first (viewers/render_thread.py runs it on a
worker thread, so the GUI thread never rasterizes). ``render(request)`` returns a ``Frame``:
top-down BGRA pixels (Qt's RGB32 layout, so showing it needs no conversion) or an error.

Why a context of its own and not Qt's: on software GL a 960x540 frame costs 20-80 ms of CPU
(llvmpipe, more on a loaded machine); drawn in a QOpenGLWidget on the GUI thread that time is an
event-loop stall, and the widget also makes Qt composite the whole window through GL each frame.

GL contract for the ghost (see viewers/ghost.py): it is drawn into MuJoCo's offscreen FBO right
after ``mjr_render``, so it meets the scene's depth; moderngl's bindings are undone before MuJoCo's
fixed-function renderer draws again. moderngl attaches to this context through an EGL function
loader (not moderngl's process-wide default context, which would be shared by every view).
Where moderngl cannot attach (OSMesa, GL < 3.3), the ghost is drawn as translucent MuJoCo geoms
and ``Frame.ghost_error`` says why.
"""
from __future__ import annotations

import ctypes
import time
from ctypes.util import find_library
from dataclasses import dataclass

import mujoco
import numpy as np

from viewers.ghost import GhostPainter, ghost_instances
from viewers.lite_scene import GL_SIGNATURES as _LITE_GL, LiteScene

SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "software", "lavapipe")

# GL enums used here.
_GL_RENDERER = 0x1F01
_GL_VERSION = 0x1F02
_GL_READ_FRAMEBUFFER = 0x8CA8
_GL_DRAW_FRAMEBUFFER = 0x8CA9
_GL_COLOR_BUFFER_BIT = 0x4000
_GL_NEAREST = 0x2600
_GL_BGRA = 0x80E1
_GL_UNSIGNED_BYTE = 0x1401
_GL_ARRAY_BUFFER = 0x8892
_GL_ELEMENT_ARRAY_BUFFER = 0x8893
_GL_PACK_ALIGNMENT = 0x0D05
_GL_TEXTURE_2D = 0x0DE1
_GL_TEXTURE_CUBE_MAP = 0x8513
_GL_TEXTURE_MIN_FILTER = 0x2801
_GL_LINEAR = 0x2601
_GL_LINEAR_MIPMAP_NEAREST = 0x2701


@dataclass(frozen=True, eq=False)
class FrameRequest:
    """What one frame shows. ``seq`` numbers the viewer's state; a frame answers one request."""

    seq: int
    model: mujoco.MjModel
    qpos: np.ndarray
    camera: mujoco.MjvCamera  # a copy; a tracking camera's lookat is moved by mjv_updateScene
    option: mujoco.MjvOption
    width: int
    height: int
    ghost_qpos: np.ndarray | None = None
    ghost_rgba: np.ndarray | None = None
    geom_rgba: np.ndarray | None = None  # (ngeom, 4) colours of the main pose; NaN rows keep the model's
    decor: tuple = ()  # copies of MjvGeom appended after the model's geoms (overlays: task markers)
    shadows: bool | None = None  # None: off on software GL (about 4x there), on otherwise
    samples: int | None = None  # MSAA; None: none on software GL (about 2.5x faster), the model's otherwise
    full_size: bool = True  # False: a reduced-resolution frame drawn while the picture moves
    lite: bool | None = None  # viewers.lite_scene's cheaper floor and sky; None: on software GL (about 1.7x there)


@dataclass(frozen=True, eq=False)
class Frame:
    seq: int
    pixels: np.ndarray | None  # (H, W, 4) uint8, top row first, bytes B, G, R, A (A forced to 255)
    render_ms: float
    gl_info: str = ""
    ghost_error: str = ""  # why the ghost fell back to MuJoCo geoms ("" while moderngl draws it)
    error: str = ""  # why nothing could be drawn (no GL context, a GL error)
    full_size: bool = True

    @property
    def width(self) -> int:
        return 0 if self.pixels is None else int(self.pixels.shape[1])

    @property
    def height(self) -> int:
        return 0 if self.pixels is None else int(self.pixels.shape[0])

    def rgb(self) -> np.ndarray:
        """The frame as an ``(H, W, 3)`` uint8 RGB array (a copy)."""
        if self.pixels is None:
            raise RuntimeError(self.error or "no pixels in this frame")
        return np.ascontiguousarray(self.pixels[..., 2::-1])


class _EglLoader:
    """GL function pointers of the current EGL context, for ``moderngl.create_context(context=...)``."""

    def __init__(self) -> None:
        lib = ctypes.CDLL(find_library("EGL") or "libEGL.so.1")
        self._proc = ctypes.cast(lib.eglGetProcAddress, ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_char_p))

    def load_opengl_function(self, name: str) -> int:
        return self._proc(name.encode()) or 0


class _GL:
    """The few GL calls made here, through ctypes (which releases the GIL while they run).

    Not PyOpenGL: its glReadPixels into an array miscounts references to None (28 a call here,
    PyOpenGL 3.1 on Python 3.11), and the viewer, which reads thousands of frames, aborted with
    "Fatal Python error: none_dealloc" inside it.
    """

    _SIGNATURES = {
        "glGetString": (ctypes.c_char_p, [ctypes.c_uint]),
        "glBindFramebuffer": (None, [ctypes.c_uint, ctypes.c_uint]),
        "glBlitFramebuffer": (None, [ctypes.c_int] * 8 + [ctypes.c_uint, ctypes.c_uint]),
        "glPixelStorei": (None, [ctypes.c_uint, ctypes.c_int]),
        "glReadPixels": (None, [ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_uint,
                                ctypes.c_uint, ctypes.c_void_p]),
        "glUseProgram": (None, [ctypes.c_uint]),
        "glBindVertexArray": (None, [ctypes.c_uint]),
        "glBindBuffer": (None, [ctypes.c_uint, ctypes.c_uint]),
        "glBindTexture": (None, [ctypes.c_uint, ctypes.c_uint]),
        "glTexParameteri": (None, [ctypes.c_uint, ctypes.c_uint, ctypes.c_int]),
        **_LITE_GL,
    }

    def __init__(self, platform: str) -> None:
        if platform == "egl":
            proc = _EglLoader().load_opengl_function
        else:  # OSMesa: its library exports the GL entry points
            lib = ctypes.CDLL(find_library("OSMesa") or "libOSMesa.so.8")

            def proc(name: str) -> int:
                return ctypes.cast(getattr(lib, name), ctypes.c_void_p).value or 0
        for name, (res, args) in self._SIGNATURES.items():
            addr = proc(name)
            if not addr:
                raise RuntimeError(f"no {name} in the {platform} GL library")
            setattr(self, name, ctypes.CFUNCTYPE(res, *args)(addr))


_GEOM_FIELDS = tuple(f for f in dir(mujoco.MjvGeom) if not f.startswith("_"))


def copy_geom(dst: mujoco.MjvGeom, src: mujoco.MjvGeom) -> None:
    """Copy every field of ``src`` into ``dst`` (a slot of another scene)."""
    for f in _GEOM_FIELDS:
        v = getattr(src, f)
        if isinstance(v, np.ndarray):
            getattr(dst, f)[...] = v
        else:
            setattr(dst, f, v)


def _make_context(width: int, height: int):
    """A headless GL context current in this thread: EGL, else OSMesa. Returns (context, platform)."""
    errors = []
    for platform in ("egl", "osmesa"):
        try:
            mod = __import__(f"mujoco.{platform}", fromlist=["GLContext"])
            ctx = mod.GLContext(width, height)
            ctx.make_current()
            return ctx, platform
        except Exception as exc:  # missing libEGL/libOSMesa, or PyOpenGL already bound to another platform
            errors.append(f"{platform}: {type(exc).__name__}: {exc}")
    raise RuntimeError("no headless GL context (" + "; ".join(errors) + "). Install Mesa's EGL "
                       "(Debian: libegl1 libgl1-mesa-dri) or set PYOPENGL_PLATFORM=egl before starting.")


class SceneRenderer:
    """MuJoCo's renderer and the ghost painter in a GL context owned by the thread that first renders.

    ``software_filtering`` (default on): on software GL, sample the skybox without mipmaps and 2D
    textures from the nearest mipmap instead of blending two (see ``_filter_textures``). A request's
    ``lite`` (by default on software GL) draws ``viewers.lite_scene``'s cheaper copy of its model instead.
    """

    def __init__(self, max_size: tuple[int, int] = (1920, 1080), software_filtering: bool = True) -> None:
        self._max_size = max_size
        self._software_filtering = software_filtering
        self._glctx = None
        self._platform = ""
        self._gl: _GL | None = None
        self._error = ""
        self.gl_info = ""
        self._model: mujoco.MjModel | None = None
        self._mjr: mujoco.MjrContext | None = None
        self._mjr_samples = -1
        self._scene: mujoco.MjvScene | None = None
        self._data: mujoco.MjData | None = None
        self._ghost_data: mujoco.MjData | None = None
        self._painter: GhostPainter | None = None
        self._lite: LiteScene | None = None  # the cheaper copy of the last model drawn lite
        self._ghost_error = ""
        self._buf = np.empty((0, 0, 4), np.uint8)

    # --- GL setup -------------------------------------------------------------------------------
    def _ensure_context(self) -> None:
        if self._glctx is not None or self._error:
            return
        try:
            self._glctx, self._platform = _make_context(*self._max_size)
            self._gl = gl = _GL(self._platform)
            renderer = gl.glGetString(_GL_RENDERER) or b""
            version = gl.glGetString(_GL_VERSION) or b""
            self.gl_info = f"{renderer.decode()} | {version.decode()} ({self._platform})"
        except Exception as exc:
            self._error = str(exc)

    def is_software(self) -> bool:
        r = self.gl_info.lower()
        return any(s in r for s in SOFTWARE_RENDERERS)

    @property
    def drawing_model(self) -> mujoco.MjModel | None:
        """The model the last frame was drawn from: the request's, or its lite copy."""
        return self._model

    def _lite_scene(self, model: mujoco.MjModel) -> LiteScene:
        if self._lite is None or self._lite.source is not model:
            self._lite = LiteScene(model)
        return self._lite

    def _setup_model(self, model: mujoco.MjModel, samples: int) -> None:
        """(Re)make MuJoCo's GL resources for ``model`` with ``samples`` MSAA samples."""
        if model is self._model and samples == self._mjr_samples:
            return
        self._release_painter()  # its wrapped framebuffer ids belong to the old MjrContext
        if self._mjr is not None:
            self._mjr.free()
            self._mjr = None
        if model is not self._model:
            self._model = model
            self._scene = mujoco.MjvScene(model, maxgeom=2000)
            self._data = mujoco.MjData(model)
            self._ghost_data = None
        q = model.vis.quality
        model_samples = int(q.offsamples)
        q.offsamples = samples  # MjrContext reads it; the model is left as it was
        try:
            self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        finally:
            q.offsamples = model_samples
        self._mjr_samples = samples
        if self._software_filtering and self.is_software():
            self._filter_textures()
        if self._lite is not None and model is self._lite.model:
            self._lite.filter_textures(self._gl, self._mjr)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)

    def _filter_textures(self) -> None:
        """Cheaper texture sampling on software GL, where the sky and the checker floor cost more than
        everything else in a frame (llvmpipe at 960x540: the skybox alone about 4 ms of 23, the floor's
        texture about 7).

        The skybox (a smooth gradient, magnified on screen) is sampled without mipmaps: the same
        pixels, about 1.5-2.5 ms less. 2D textures (the floor) are sampled bilinearly from the nearest
        mipmap rather than trilinearly from two: about 1.5-3 ms less, a mean pixel difference of 0.1
        of 255 on the floor. MuJoCo sets LINEAR_MIPMAP_LINEAR on both when it uploads them.
        """
        gl, ctx = self._gl, self._mjr
        for i in range(ctx.ntexture):
            if ctx.textureType[i] == mujoco.mjtTexture.mjTEXTURE_SKYBOX:
                target, min_filter = _GL_TEXTURE_CUBE_MAP, _GL_LINEAR
            elif ctx.textureType[i] == mujoco.mjtTexture.mjTEXTURE_2D:
                target, min_filter = _GL_TEXTURE_2D, _GL_LINEAR_MIPMAP_NEAREST
            else:  # cube maps on geoms keep their mipmaps
                continue
            gl.glBindTexture(target, int(ctx.texture[i]))
            gl.glTexParameteri(target, _GL_TEXTURE_MIN_FILTER, min_filter)
            gl.glBindTexture(target, 0)

    def _ensure_size(self, w: int, h: int) -> None:
        ctx = self._mjr
        if w > ctx.offWidth or h > ctx.offHeight:
            mujoco.mjr_resizeOffscreen(max(w, ctx.offWidth), max(h, ctx.offHeight), ctx)
            self._release_painter()  # MuJoCo made new framebuffers

    # --- drawing --------------------------------------------------------------------------------
    def render(self, req: FrameRequest) -> Frame:
        t0 = time.perf_counter()
        self._ensure_context()
        if self._error:
            return Frame(req.seq, None, 0.0, self.gl_info, error=self._error, full_size=req.full_size)
        try:
            pixels = self._draw(req)
        except Exception as exc:  # a GL error must not kill the thread; the view shows the reason
            return Frame(req.seq, None, 0.0, self.gl_info, error=f"{type(exc).__name__}: {exc}",
                         full_size=req.full_size)
        return Frame(req.seq, pixels, 1000.0 * (time.perf_counter() - t0), self.gl_info, self._ghost_error,
                     full_size=req.full_size)

    def _draw(self, req: FrameRequest) -> np.ndarray:
        software = self.is_software()
        lite = self._lite_scene(req.model) if (software if req.lite is None else req.lite) else None
        m = req.model if lite is None else lite.model  # a new model gets a new MjvScene: no lite flags left
        samples = req.samples if req.samples is not None else (0 if software else int(m.vis.quality.offsamples))
        self._setup_model(m, int(samples))
        w, h = max(1, int(req.width)), max(1, int(req.height))
        self._ensure_size(w, h)
        d, scn, opt, cam = self._data, self._scene, req.option, req.camera
        self._forward(d, req.qpos)
        mujoco.mjv_updateScene(m, d, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
        if req.geom_rgba is not None:
            _apply_geom_rgba(scn, req.geom_rgba)
        painter = None
        if req.ghost_qpos is not None:
            if self._ghost_data is None:
                self._ghost_data = mujoco.MjData(m)
            self._forward(self._ghost_data, req.ghost_qpos)
            painter = self._ghost_painter()
            if painter is None:  # MuJoCo's translucent geoms stand in
                n0 = scn.ngeom
                mujoco.mjv_addGeoms(m, self._ghost_data, opt, None, mujoco.mjtCatBit.mjCAT_DYNAMIC, scn)
                for i in range(n0, scn.ngeom):
                    scn.geoms[i].rgba[:] = req.ghost_rgba
        for g in req.decor:
            if scn.ngeom >= scn.maxgeom:
                break
            copy_geom(scn.geoms[scn.ngeom], g)
            scn.ngeom += 1
        shadows = (not software) if req.shadows is None else bool(req.shadows)
        scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = shadows
        if lite is not None:
            lite.prepare(self._gl, scn, cam)

        ctx = self._mjr
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, ctx)
        mujoco.mjr_render(mujoco.MjrRect(0, 0, w, h), scn, ctx)
        if lite is not None:
            lite.paint_sky(self._gl, scn, w, h)  # before the ghost, which blends over it
        if painter is not None:
            self._draw_ghost(painter, req, w, h)
        return self._read(w, h)

    def _read(self, w: int, h: int) -> np.ndarray:
        """The frame's pixels, resolving MSAA first; glReadPixels waits for the rasterizer (GIL released)."""
        gl, ctx = self._gl, self._mjr
        src = ctx.offFBO
        if ctx.offSamples > 0 and ctx.offFBO_r:
            gl.glBindFramebuffer(_GL_READ_FRAMEBUFFER, ctx.offFBO)
            gl.glBindFramebuffer(_GL_DRAW_FRAMEBUFFER, ctx.offFBO_r)
            gl.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, _GL_COLOR_BUFFER_BIT, _GL_NEAREST)
            src = ctx.offFBO_r
        gl.glBindFramebuffer(_GL_READ_FRAMEBUFFER, src)
        gl.glPixelStorei(_GL_PACK_ALIGNMENT, 1)
        if self._buf.shape[:2] != (h, w):
            self._buf = np.empty((h, w, 4), np.uint8)
        gl.glReadPixels(0, 0, w, h, _GL_BGRA, _GL_UNSIGNED_BYTE, self._buf.ctypes.data)
        gl.glBindFramebuffer(_GL_READ_FRAMEBUFFER, ctx.offFBO)
        gl.glBindFramebuffer(_GL_DRAW_FRAMEBUFFER, ctx.offFBO)
        out = self._buf[::-1].copy()  # GL's rows start at the bottom
        out[..., 3] = 255  # MuJoCo leaves alpha < 1 where it blends (the horizon haze)
        return out

    def _forward(self, data: mujoco.MjData, qpos: np.ndarray) -> None:
        data.qpos[:] = qpos
        mujoco.mj_kinematics(self._model, data)
        mujoco.mj_comPos(self._model, data)  # subtree_com, which the tracking camera and key light follow
        mujoco.mj_camlight(self._model, data)  # light positions and directions

    def _ghost_painter(self) -> GhostPainter | None:
        """The moderngl painter of this context (made on first use); None after it failed."""
        if self._painter is None and not self._ghost_error:
            try:
                if self._platform != "egl":
                    raise RuntimeError(f"moderngl cannot attach to a {self._platform} context here")
                self._painter = GhostPainter(loader=_EglLoader())
            except Exception as exc:  # e.g. a context older than GL 3.3
                self._ghost_error = f"{type(exc).__name__}: {exc}"
        return self._painter

    def _draw_ghost(self, painter: GhostPainter, req: FrameRequest, w: int, h: int) -> None:
        scn = self._scene
        cam = mujoco.mjv_averageCamera(scn.camera[0], scn.camera[1])  # what mjr_render drew with
        try:
            painter.draw(self._mjr.offFBO, w, h, cam, ghost_instances(req.model, self._ghost_data, req.ghost_rgba))
        except Exception as exc:  # from the next frame on, MuJoCo's translucent geoms stand in
            self._ghost_error = f"{type(exc).__name__}: {exc}"
            self._release_painter()
        # Leave no shader program, vertex array or buffer bound for MuJoCo's fixed-function renderer.
        gl = self._gl
        gl.glUseProgram(0)
        gl.glBindVertexArray(0)
        gl.glBindBuffer(_GL_ARRAY_BUFFER, 0)
        gl.glBindBuffer(_GL_ELEMENT_ARRAY_BUFFER, 0)

    def _release_painter(self) -> None:
        if self._painter is not None:
            painter, self._painter = self._painter, None
            try:
                painter.release()
            except Exception:  # releasing in a context that is going away: nothing left to free
                pass

    def close(self) -> None:
        """Free the GL resources (from the rendering thread)."""
        if self._glctx is None:
            return
        try:
            self._glctx.make_current()
            self._release_painter()
            if self._mjr is not None:
                self._mjr.free()
        finally:
            self._mjr = None
            glctx, self._glctx = self._glctx, None
            glctx.free()


def _apply_geom_rgba(scn: mujoco.MjvScene, rgba: np.ndarray) -> None:
    for i in range(scn.ngeom):
        g = scn.geoms[i]
        if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and 0 <= g.objid < len(rgba) and not np.isnan(rgba[g.objid, 0]):
            g.rgba[:] = rgba[g.objid]
