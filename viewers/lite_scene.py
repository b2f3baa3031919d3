"""A cheaper look of a MuJoCo scene, the viewer's default on software GL (View ▸ High-quality
rendering draws the model's own look).

Architecture: no Qt. ``LiteScene(model)`` makes a private copy of a model that only the viewer's
renderer (viewers/frame_renderer.py) draws; the caller's model, and so the physics, are untouched.
In the copy:

- each infinite floor (a plane of size 0) is a finite square, ``FLOOR_EXTENT`` model extents across
  each way from its centre (26 m for the humanoid), subdivided as finely as MuJoCo subdivides an
  infinite plane (it lights per vertex), and moved under the camera each frame in whole periods of
  its texture, as MuJoCo moves an infinite plane, so the checker stays where it was;
- a floor texture that is a 2x2 checker (MuJoCo's builtin checker) is two by two texels, sampled
  nearest without mipmaps (the same squares up close);
- fog in the haze colour fades the floor out before its edge, which the fog hides, and the sky is
  painted behind the scene (``paint_sky``): the skybox's colours by direction at a few dozen
  vertices, haze below the horizon, instead of MuJoCo's skybox pass.

Why, measured on llvmpipe at 960x540 on this 2-core machine (renderer alone, interleaved rounds):
the full scene takes 20-21 ms a frame. MuJoCo's infinite floor is a 200x200 grid of quads over
2.1 zfar (180 m here), all 40,000 transformed and lit each frame though only a wedge is in view:
the finite floor alone takes a frame to 14 ms. Sampling the 512x512 checker with mipmaps costs
about 2.5 ms more than 2x2 texels; the skybox, a cube map sampled at every sky pixel, about 1.5 ms
more than the painted sky. Together: 11-13 ms, 80-90 frames/s. The finite floor with neither the fog
nor the painted sky shows its edge and corners against the skybox; the fog without the painted sky
turns the skybox into one flat colour.

What is lost, and comes back with High-quality rendering: the floor beyond ~18 m (in the fog, where
the full scene shows mipmapped grey haze), a skybox image's detail (a painted sky interpolates
its colours between vertices: a gradient sky, the studio's, looks the same), and trilinear
filtering of the checker at grazing angles.
"""
from __future__ import annotations

import copy
import ctypes

import mujoco
import numpy as np

FLOOR_EXTENT = 15.0  # half size of a finite floor in model extents, rounded up to whole texture periods
FOG_START, FOG_END = 0.3, 0.7  # fog, as shares of the floor's half size: opaque before its nearest edge
HAZE_BAND = 0.02  # below the horizon the painted sky turns to the haze colour over this (sin of the angle)
SKY_GRID = (17, 5)  # rows, columns of the painted sky's vertices

# GL enums (fixed-function GL, which MuJoCo's compatibility context has).
_GL_PROJECTION, _GL_MODELVIEW = 0x1701, 0x1700
_GL_ALL_ATTRIB_BITS, _GL_CLIENT_VERTEX_ARRAY_BIT = 0x000FFFFF, 0x00000002
_GL_DEPTH_TEST, _GL_GEQUAL = 0x0B71, 0x0206
_GL_VERTEX_ARRAY, _GL_COLOR_ARRAY = 0x8074, 0x8076
_GL_FLOAT, _GL_UNSIGNED_INT, _GL_TRIANGLES = 0x1406, 0x1405, 0x0004
_GL_FRONT_AND_BACK, _GL_FILL = 0x0408, 0x1B02
_GL_ARRAY_BUFFER, _GL_ELEMENT_ARRAY_BUFFER = 0x8892, 0x8893
_GL_FOG_START, _GL_FOG_END = 0x0B63, 0x0B64
_GL_TEXTURE_2D, _GL_TEXTURE_MIN_FILTER, _GL_TEXTURE_MAG_FILTER, _GL_NEAREST = 0x0DE1, 0x2801, 0x2800, 0x2600
_OFF_FOR_SKY = (0x0B50, 0x0DE1, 0x8513, 0x0B44, 0x0BE2, 0x0B60, 0x0BC0, 0x0B90,  # lighting, 2D/cube textures,
                0x0C60, 0x0C61, 0x0C62, 0x0C63)  # culling, blending, fog, alpha and stencil tests, texgen

GL_SIGNATURES = {  # what this module calls, for viewers.frame_renderer._GL
    "glPushAttrib": (None, [ctypes.c_uint]),
    "glPopAttrib": (None, []),
    "glPushClientAttrib": (None, [ctypes.c_uint]),
    "glPopClientAttrib": (None, []),
    "glMatrixMode": (None, [ctypes.c_uint]),
    "glPushMatrix": (None, []),
    "glPopMatrix": (None, []),
    "glLoadIdentity": (None, []),
    "glEnable": (None, [ctypes.c_uint]),
    "glDisable": (None, [ctypes.c_uint]),
    "glDepthFunc": (None, [ctypes.c_uint]),
    "glDepthMask": (None, [ctypes.c_ubyte]),
    "glDepthRange": (None, [ctypes.c_double, ctypes.c_double]),
    "glPolygonMode": (None, [ctypes.c_uint, ctypes.c_uint]),
    "glEnableClientState": (None, [ctypes.c_uint]),
    "glVertexPointer": (None, [ctypes.c_int, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]),
    "glColorPointer": (None, [ctypes.c_int, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]),
    "glDrawElements": (None, [ctypes.c_uint, ctypes.c_int, ctypes.c_uint, ctypes.c_void_p]),
    "glFogf": (None, [ctypes.c_uint, ctypes.c_float]),
}


class LiteScene:
    """The cheaper copy of ``source`` and what to do each frame; ``model is source`` when nothing applies."""

    def __init__(self, source: mujoco.MjModel) -> None:
        self.source = source
        floors = [i for i in range(source.ngeom) if source.geom_type[i] == mujoco.mjtGeom.mjGEOM_PLANE
                  and min(source.geom_size[i, :2]) <= 0 and _uniform_texture(source, i)]
        skybox = [i for i in range(source.ntex) if source.tex_type[i] == mujoco.mjtTexture.mjTEXTURE_SKYBOX]
        self.floors = floors
        self.model = copy.deepcopy(source) if floors or skybox else source
        self.textures: list[int] = []  # 2D textures shrunk to a 2x2 checker
        self.sky = _SkyColours(source, skybox[0]) if skybox else None  # MuJoCo draws the first skybox
        m = self.model
        self._step = np.zeros((len(floors), 2))  # how far a floor moves at a time, along its x and y
        for n, g in enumerate(floors):
            self._step[n], m.geom_size[g] = _finite_floor(m, g)
            tex = _floor_texture(m, g)
            if tex >= 0 and tex not in self.textures and _shrink_checker(m, tex):
                self.textures.append(tex)
        self.half_size = float(m.geom_size[floors, :2].min()) if floors else 0.0
        if floors:  # fade into what is behind the floor's edge: the painted haze, or MuJoCo's black
            m.vis.rgba.fog[:3] = self.sky.haze if self.sky is not None else 0.0

    def filter_textures(self, gl, ctx: mujoco.MjrContext) -> None:
        """Nearest texels, no mipmaps, for the shrunk checkers (after the MjrContext is made)."""
        for tex in self.textures:
            gl.glBindTexture(_GL_TEXTURE_2D, int(ctx.texture[tex]))
            gl.glTexParameteri(_GL_TEXTURE_2D, _GL_TEXTURE_MIN_FILTER, _GL_NEAREST)
            gl.glTexParameteri(_GL_TEXTURE_2D, _GL_TEXTURE_MAG_FILTER, _GL_NEAREST)
            gl.glBindTexture(_GL_TEXTURE_2D, 0)

    def prepare(self, gl, scn: mujoco.MjvScene, camera: mujoco.MjvCamera) -> None:
        """After ``mjv_updateScene``, before ``mjr_render``: floors under the camera, fog, no skybox pass."""
        if self.sky is not None:
            scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
        if not self.floors:
            return
        cam = mujoco.mjv_averageCamera(scn.camera[0], scn.camera[1])
        head = np.array(cam.pos, dtype=float)
        for i in range(scn.ngeom):
            g = scn.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in self.floors:
                step = self._step[self.floors.index(g.objid)]
                axes = np.array(g.mat, dtype=float).reshape(3, 3).T[:2]  # the plane's x and y in the world
                along = axes @ (head - g.pos)
                g.pos[:] = g.pos + (step * np.round(along / step)) @ axes
        # The fog starts behind what the camera looks at, so zooming out does not fog the character.
        r, start = self.half_size, max(FOG_START * self.half_size, float(camera.distance) + self.model.stat.extent)
        scn.flags[mujoco.mjtRndFlag.mjRND_FOG] = True
        gl.glFogf(_GL_FOG_START, start)
        gl.glFogf(_GL_FOG_END, max(FOG_END * r, start + 0.2 * r))

    def paint_sky(self, gl, scn: mujoco.MjvScene, width: int, height: int) -> None:
        """After ``mjr_render``: the sky where MuJoCo drew nothing (depth still cleared), GL state kept."""
        if self.sky is None:
            return
        verts, colours, index = self.sky.grid(mujoco.mjv_averageCamera(scn.camera[0], scn.camera[1]),
                                              width / max(1, height))
        gl.glPushAttrib(_GL_ALL_ATTRIB_BITS)
        gl.glPushClientAttrib(_GL_CLIENT_VERTEX_ARRAY_BIT)
        for mode in (_GL_PROJECTION, _GL_MODELVIEW):
            gl.glMatrixMode(mode)
            gl.glPushMatrix()
            gl.glLoadIdentity()
        try:
            for cap in _OFF_FOR_SKY:
                gl.glDisable(cap)
            gl.glPolygonMode(_GL_FRONT_AND_BACK, _GL_FILL)
            # MuJoCo's depth is reversed (cleared to 0, nearer is larger): drawn at depth 0 with GEQUAL,
            # the sky lands only where nothing else did.
            gl.glEnable(_GL_DEPTH_TEST)
            gl.glDepthFunc(_GL_GEQUAL)
            gl.glDepthRange(0.0, 0.0)
            gl.glDepthMask(0)
            # Client-side arrays need no program, vertex array or buffers bound; moderngl leaves its
            # own vertex array bound when it first attaches to the context (the ghost's first frame).
            gl.glUseProgram(0)
            gl.glBindVertexArray(0)
            gl.glBindBuffer(_GL_ARRAY_BUFFER, 0)
            gl.glBindBuffer(_GL_ELEMENT_ARRAY_BUFFER, 0)
            gl.glEnableClientState(_GL_VERTEX_ARRAY)
            gl.glEnableClientState(_GL_COLOR_ARRAY)
            gl.glVertexPointer(3, _GL_FLOAT, 0, verts.ctypes.data)
            gl.glColorPointer(4, _GL_FLOAT, 0, colours.ctypes.data)
            gl.glDrawElements(_GL_TRIANGLES, index.size, _GL_UNSIGNED_INT, index.ctypes.data)
        finally:
            for mode in (_GL_MODELVIEW, _GL_PROJECTION):
                gl.glMatrixMode(mode)
                gl.glPopMatrix()
            gl.glPopClientAttrib()
            gl.glPopAttrib()


class _SkyColours:
    """A skybox texture's colours along view directions, and the painted sky's vertices for a camera."""

    def __init__(self, model: mujoco.MjModel, tex: int) -> None:
        w, c = int(model.tex_width[tex]), int(model.tex_nchannel[tex])
        data = model.tex_data[model.tex_adr[tex]:model.tex_adr[tex] + 6 * w * w * c]
        self._faces = data.reshape(6, w, w, c)[..., :3].astype(np.float32) / 255.0
        self.haze = np.array(model.vis.rgba.haze[:3], dtype=np.float32)
        rows, cols = SKY_GRID
        self._ndc = np.stack(np.meshgrid(np.linspace(-1, 1, cols), np.linspace(-1, 1, rows)), -1)
        quads = (np.arange(rows - 1)[:, None] * cols + np.arange(cols - 1)[None, :]).ravel()
        self.index = np.stack([quads, quads + 1, quads + cols, quads + 1, quads + cols + 1, quads + cols],
                              1).astype(np.uint32).ravel()
        self.verts = np.zeros((rows * cols, 3), np.float32)
        self.verts[:, :2] = self._ndc.reshape(-1, 2)
        self.verts[:, 2] = 0.5  # inside the clip volume either way GL maps depth; glDepthRange sets it to 0
        self.colours = np.ones((rows * cols, 4), np.float32)

    def lookup(self, d: np.ndarray) -> np.ndarray:
        """RGB of the skybox along unit world directions ``d`` (N, 3), as GL samples the cube map.

        MuJoCo turns the skybox upright: texture coordinates (s, t, r) = (x, z, -y)."""
        s, t, r = d[:, 0], d[:, 2], -d[:, 1]
        stc = np.stack([s, t, r], 1)
        axis = np.abs(stc).argmax(1)
        major = np.abs(stc[np.arange(len(d)), axis])
        positive = stc[np.arange(len(d)), axis] > 0
        face = 2 * axis + (~positive)
        # GL's (sc, tc) per face +x, -x, +y, -y, +z, -z
        sc = np.choose(face, [-r, r, s, s, s, -s])
        tc = np.choose(face, [-t, -t, r, -r, -t, -t])
        w = self._faces.shape[1]
        u = np.clip(((sc / major + 1) * 0.5 * w).astype(int), 0, w - 1)
        v = np.clip(((tc / major + 1) * 0.5 * w).astype(int), 0, w - 1)
        return self._faces[face, v, u]

    def grid(self, cam: mujoco.MjvGLCamera, aspect: float):
        """Vertices (normalized device coordinates), RGBA colours and triangle indices of the painted sky."""
        fwd, up = np.array(cam.forward, dtype=float), np.array(cam.up, dtype=float)
        right = np.cross(fwd, up)
        half = cam.frustum_width or 0.5 * aspect * (cam.frustum_top - cam.frustum_bottom)
        x = cam.frustum_center + self._ndc[..., 0] * half
        y = cam.frustum_bottom + (self._ndc[..., 1] + 1) * 0.5 * (cam.frustum_top - cam.frustum_bottom)
        d = (fwd * cam.frustum_near + up * y[..., None] + right * x[..., None]).reshape(-1, 3)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        below = np.clip(-d[:, 2:3] / HAZE_BAND, 0.0, 1.0)
        self.colours[:, :3] = self.lookup(d) * (1.0 - below) + self.haze * below
        return self.verts, self.colours, self.index


def _floor_texture(m: mujoco.MjModel, geom: int) -> int:
    mat = int(m.geom_matid[geom])
    return int(m.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB]) if mat >= 0 else -1


def _uniform_texture(m: mujoco.MjModel, geom: int) -> bool:
    """A finite stand-in draws the same squares only if the texture repeats per metre (texuniform)
    or there is none; MuJoCo stretches a non-uniform texture over a finite plane."""
    mat = int(m.geom_matid[geom])
    return _floor_texture(m, geom) < 0 or bool(m.mat_texuniform[mat])


def _finite_floor(m: mujoco.MjModel, geom: int) -> tuple[np.ndarray, np.ndarray]:
    """(step, size) of an infinite plane's finite stand-in: MuJoCo's step for moving an infinite plane
    (two texture periods, or its grid cell without a texture) and a size of whole periods whose grid
    cells match the infinite plane's (MuJoCo: 200 cells over 2.1 zfar plus two steps)."""
    zfar = m.vis.map.zfar * m.stat.extent
    mat = int(m.geom_matid[geom])
    repeat = m.mat_texrepeat[mat] if mat >= 0 else np.zeros(2)
    period = np.where(repeat > 0, 2.0 / np.maximum(repeat, 1e-9), 2.1 * zfar / (mujoco.mjMAXPLANEGRID - 2))
    cell = (2.1 * zfar + 2 * period.max()) / mujoco.mjMAXPLANEGRID
    half = np.ceil(FLOOR_EXTENT * m.stat.extent / period) * period  # whole periods: the checker's phase kept
    return 2 * period, np.array([half[0], half[1], 0.5 * cell])  # size[2]: half a grid cell, MuJoCo's spacing


def _shrink_checker(m: mujoco.MjModel, tex: int) -> bool:
    """Make a 2D texture that is a 2x2 checker (four uniform quadrants) two by two texels, in place."""
    w, h, c = int(m.tex_width[tex]), int(m.tex_height[tex]), int(m.tex_nchannel[tex])
    if m.tex_type[tex] != mujoco.mjtTexture.mjTEXTURE_2D or w % 2 or h % 2 or w < 2 or h < 2:
        return False
    adr = int(m.tex_adr[tex])
    img = m.tex_data[adr:adr + w * h * c].reshape(h, w, c)
    small = img[h // 4::h // 2, w // 4::w // 2][:2, :2].copy()
    if not np.array_equal(img, np.repeat(np.repeat(small, h // 2, 0), w // 2, 1)):
        return False
    m.tex_width[tex], m.tex_height[tex] = 2, 2
    m.tex_data[adr:adr + small.size] = small.ravel()
    return True
