"""The ghost: a translucent second character drawn with moderngl over MuJoCo's rendered frame.

Architecture: ``ghost_instances`` (no GL) turns a posed ``MjData`` into one model matrix and
colour per primitive (sphere, cylinder, box; a capsule is a cylinder and two spheres), and
``camera_matrices`` turns MuJoCo's GL camera into view and projection matrices. ``GhostPainter``
owns the moderngl objects and draws those instances into a framebuffer it is handed by GL id.

Why moderngl and not more MuJoCo geoms: the ghost is drawn as a single translucent shell (a
depth-only pass, then one colour pass where the ghost's nearest surface is), so limbs that
overlap do not blend twice and the ghost reads as one figure; MuJoCo's renderer blends each
translucent geom separately.

GL contract (see DESIGN.md, "Rendering pitfalls seen here"):
  - ``draw`` runs in MuJoCo's context right after ``mjr_render``, into MuJoCo's offscreen FBO,
    so the ghost is depth-tested against the scene MuJoCo just drew and is part of the frame
    that is read back and shown (and saved by screenshots and recordings).
  - MuJoCo renders with reversed depth (near plane at depth 1, far at 0) and, when the driver has
    ARB_clip_control, a [0, 1] clip range. Instead of depending on that setting, the vertex
    shader puts every vertex mid-range (z = w/2, inside both clip conventions; points behind the
    camera are still clipped) and the fragment shader writes MuJoCo's depth for the fragment's
    eye distance: near * (far - d) / ((far - near) * d).
  - moderngl leaves its program, vertex array and buffers bound; MuJoCo's fixed-function
    renderer would draw through them on the next frame, so the caller resets them (``unbind``).
"""
from __future__ import annotations

import mujoco
import numpy as np

GHOST_RGBA = (0.80, 0.90, 1.00, 0.45)

_SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX = (int(t) for t in (
    mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_ELLIPSOID,
    mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX))

# --- geometry (no GL) ---------------------------------------------------------------------------


def sphere_mesh(stacks: int = 10, slices: int = 16) -> np.ndarray:
    """Triangles of the unit sphere, ``(n, 6)`` float32 rows of position and normal."""
    th = np.linspace(0.0, np.pi, stacks + 1)
    ph = np.linspace(0.0, 2 * np.pi, slices + 1)
    p = np.stack([np.outer(np.sin(th), np.cos(ph)), np.outer(np.sin(th), np.sin(ph)),
                  np.outer(np.cos(th), np.ones_like(ph))], axis=-1)
    tris = []
    for i in range(stacks):
        for j in range(slices):
            a, b, c, d = p[i, j], p[i + 1, j], p[i + 1, j + 1], p[i, j + 1]
            tris += [a, b, c, a, c, d]
    v = np.asarray(tris, dtype=np.float32)
    return np.concatenate([v, v], axis=1)  # a unit sphere's normal is its position


def cylinder_mesh(slices: int = 16) -> np.ndarray:
    """Triangles of the closed cylinder of radius 1 from z = -1 to z = 1, position and normal."""
    ph = np.linspace(0.0, 2 * np.pi, slices + 1)
    ring = np.stack([np.cos(ph), np.sin(ph), np.zeros_like(ph)], axis=1)
    rows = []
    for j in range(slices):
        r0, r1 = ring[j], ring[j + 1]
        lo0, lo1, hi0, hi1 = r0 - [0, 0, 1], r1 - [0, 0, 1], r0 + [0, 0, 1], r1 + [0, 0, 1]
        for p, n in ((lo0, r0), (lo1, r1), (hi1, r1), (lo0, r0), (hi1, r1), (hi0, r0)):
            rows.append(np.concatenate([p, n]))
        for z in (-1.0, 1.0):  # caps
            n = np.array([0.0, 0.0, z])
            for p in ((0.0, 0.0, z), (*r0[:2], z), (*r1[:2], z)):
                rows.append(np.concatenate([p, n]))
    return np.asarray(rows, dtype=np.float32)


def box_mesh() -> np.ndarray:
    """Triangles of the cube [-1, 1]^3, position and normal."""
    rows = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, w = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]
            corners = [n + su * u + sw * w for su, sw in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            for k in (0, 1, 2, 0, 2, 3):
                rows.append(np.concatenate([corners[k], n]))
    return np.asarray(rows, dtype=np.float32)


SHAPES = ("sphere", "cylinder", "box")


def _matrix(pos: np.ndarray, rot: np.ndarray, scale) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rot * np.asarray(scale, dtype=float)[None, :]
    m[:3, 3] = pos
    return m


def ghost_instances(model: mujoco.MjModel, data: mujoco.MjData, rgba=GHOST_RGBA) -> dict[str, np.ndarray]:
    """Per shape, ``(k, 20)`` float32 instance rows: the model matrix by columns, then the colour.

    Only the character's geoms (those on a body other than the world) are included; ``data``
    must hold the pose's kinematics (``mj_kinematics``). Meshes and height fields are skipped
    (the humanoid has none).
    """
    out: dict[str, list[np.ndarray]] = {s: [] for s in SHAPES}
    colour = np.asarray(rgba, dtype=float)
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0:
            continue
        t = int(model.geom_type[g])  # ints: a numpy int equals MuJoCo's enum, yet `in` does not find it
        pos, rot, size = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3), model.geom_size[g]
        if t == _SPHERE:
            out["sphere"].append(_matrix(pos, rot, (size[0],) * 3))
        elif t == _ELLIPSOID:
            out["sphere"].append(_matrix(pos, rot, size[:3]))
        elif t == _BOX:
            out["box"].append(_matrix(pos, rot, size[:3]))
        elif t in (_CAPSULE, _CYLINDER):
            r, h = size[0], size[1]
            out["cylinder"].append(_matrix(pos, rot, (r, r, h)))
            if t == _CAPSULE:
                for end in (-1.0, 1.0):
                    out["sphere"].append(_matrix(pos + end * h * rot[:, 2], rot, (r, r, r)))
    result = {}
    for shape, mats in out.items():
        rows = np.zeros((len(mats), 20), dtype=np.float32)
        for i, m in enumerate(mats):
            rows[i, :16] = m.T.reshape(-1)  # column-major, as GLSL reads a mat4
            rows[i, 16:] = colour
        result[shape] = rows
    return result


def camera_matrices(cam: mujoco.MjvGLCamera, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """View and (standard, not reversed) projection matrices of MuJoCo's GL camera for a viewport.

    The frustum's half width follows the viewport's aspect ratio, as ``mjr_render`` computes it.
    """
    f = np.asarray(cam.forward, dtype=float)
    f = f / np.linalg.norm(f)
    up = np.asarray(cam.up, dtype=float)
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = s, u, -f
    view[:3, 3] = -view[:3, :3] @ np.asarray(cam.pos, dtype=float)
    b, t, n, fa = cam.frustum_bottom, cam.frustum_top, cam.frustum_near, cam.frustum_far
    half = cam.frustum_width if cam.frustum_width else 0.5 * width / max(1, height) * (t - b)
    left, right = cam.frustum_center - half, cam.frustum_center + half
    proj = np.zeros((4, 4))
    if cam.orthographic:
        proj[0, 0], proj[1, 1], proj[2, 2] = 2 / (right - left), 2 / (t - b), -2 / (fa - n)
        proj[0, 3], proj[1, 3], proj[2, 3], proj[3, 3] = -(right + left) / (right - left), -(t + b) / (t - b), \
            -(fa + n) / (fa - n), 1.0
    else:
        proj[0, 0], proj[0, 2] = 2 * n / (right - left), (right + left) / (right - left)
        proj[1, 1], proj[1, 2] = 2 * n / (t - b), (t + b) / (t - b)
        proj[2, 2], proj[2, 3] = -(fa + n) / (fa - n), -2 * fa * n / (fa - n)
        proj[3, 2] = -1.0
    return view, proj


# --- drawing (moderngl) -------------------------------------------------------------------------

_VERTEX = """
#version 330
uniform mat4 view;
uniform mat4 proj;
in vec3 in_pos;
in vec3 in_normal;
in vec4 in_m0;
in vec4 in_m1;
in vec4 in_m2;
in vec4 in_m3;
in vec4 in_rgba;
out vec3 v_normal;
out vec3 v_eye;
out vec4 v_rgba;
void main() {
    mat4 model = mat4(in_m0, in_m1, in_m2, in_m3);
    vec4 eye = view * model * vec4(in_pos, 1.0);
    v_eye = eye.xyz;
    v_normal = mat3(view) * (transpose(inverse(mat3(model))) * in_normal);
    v_rgba = in_rgba;
    vec4 clip = proj * eye;
    gl_Position = vec4(clip.xy, 0.5 * clip.w, clip.w);  // depth comes from the fragment shader
}
"""

_FRAGMENT = """
#version 330
uniform float near;
uniform float far;
uniform bool orthographic;
in vec3 v_normal;
in vec3 v_eye;
in vec4 v_rgba;
out vec4 f_colour;
void main() {
    float d = max(-v_eye.z, 1e-6);
    if (d < near || d > far) discard;
    gl_FragDepth = orthographic ? (far - d) / (far - near) : near * (far - d) / ((far - near) * d);
    vec3 n = normalize(v_normal);
    vec3 to_eye = orthographic ? vec3(0.0, 0.0, 1.0) : normalize(-v_eye);
    float lit = abs(dot(n, to_eye));
    float rim = pow(1.0 - lit, 2.0);  // a bright outline keeps the shell's silhouette readable
    f_colour = vec4(v_rgba.rgb * (0.45 + 0.55 * lit) + 0.35 * rim, min(1.0, v_rgba.a + 0.4 * rim * v_rgba.a));
}
"""


def _f32(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, dtype=np.float32).tobytes()  # column-major


class GhostPainter:
    """moderngl resources for drawing ghosts in the GL context current at construction.

    ``loader`` (an object with ``load_opengl_function(name) -> address``) says how to find that
    context's GL functions. Pass one whenever more than one context may paint ghosts: without it
    moderngl attaches to the current context once and hands that same Context object to every later
    caller in the process, whichever context is current then.
    """

    def __init__(self, loader=None) -> None:
        import moderngl

        self._mgl = moderngl
        # The context is MuJoCo's (a compatibility profile): moderngl attaches to it, it does not own it.
        self.ctx = moderngl.create_context(context=loader) if loader is not None else moderngl.create_context()
        self.prog = self.ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        meshes = {"sphere": sphere_mesh(), "cylinder": cylinder_mesh(), "box": box_mesh()}
        self._count = {k: len(v) for k, v in meshes.items()}
        self._vbo = {k: self.ctx.buffer(v.tobytes()) for k, v in meshes.items()}
        self._ibo = {k: self.ctx.buffer(reserve=64 * 80, dynamic=True) for k in SHAPES}
        self._vao = {k: self.ctx.vertex_array(self.prog, [
            (self._vbo[k], "3f 3f", "in_pos", "in_normal"),
            (self._ibo[k], "4f 4f 4f 4f 4f/i", "in_m0", "in_m1", "in_m2", "in_m3", "in_rgba"),
        ]) for k in SHAPES}
        self._fbos: dict[tuple[int, int, int], object] = {}

    def draw(self, framebuffer: int, width: int, height: int, cam: mujoco.MjvGLCamera,
             instances: dict[str, np.ndarray]) -> None:
        """Draw the instances into GL framebuffer ``framebuffer`` (which holds MuJoCo's depth)."""
        mgl = self._mgl
        # Wrapped once per id and size (MuJoCo makes a new buffer when it resizes); never released
        # here, since releasing a detected framebuffer would delete MuJoCo's.
        key = (int(framebuffer), int(width), int(height))
        fbo = self._fbos.get(key)
        if fbo is None:
            fbo = self._fbos[key] = self.ctx.detect_framebuffer(framebuffer)
        view, proj = camera_matrices(cam, width, height)
        self.prog["view"].write(_f32(view))
        self.prog["proj"].write(_f32(proj))
        self.prog["near"].value = float(cam.frustum_near)
        self.prog["far"].value = float(cam.frustum_far)
        self.prog["orthographic"].value = bool(cam.orthographic)
        live = []
        for k in SHAPES:
            rows = instances.get(k)
            if rows is None or not len(rows):
                continue
            if rows.nbytes > self._ibo[k].size:
                self._ibo[k].orphan(rows.nbytes)
            self._ibo[k].write(np.ascontiguousarray(rows, dtype=np.float32).tobytes())
            live.append((k, len(rows)))
        if not live:
            return
        fbo.use()
        self.ctx.viewport = (0, 0, width, height)
        self.ctx.enable_only(mgl.DEPTH_TEST | mgl.BLEND)  # no culling: the depth pass needs no winding order
        self.ctx.blend_func = mgl.SRC_ALPHA, mgl.ONE_MINUS_SRC_ALPHA
        # Pass 1: the ghost's nearest surface into the depth buffer (reversed depth: greater is nearer).
        self.ctx.depth_func = ">"
        fbo.color_mask = (False, False, False, False)
        fbo.depth_mask = True
        for k, n in live:
            self._vao[k].render(mgl.TRIANGLES, vertices=self._count[k], instances=n)
        # Pass 2: colour only where that surface is, once per pixel.
        self.ctx.depth_func = ">="
        fbo.color_mask = (True, True, True, False)
        fbo.depth_mask = False
        for k, n in live:
            self._vao[k].render(mgl.TRIANGLES, vertices=self._count[k], instances=n)
        fbo.color_mask = (True, True, True, True)
        fbo.depth_mask = True
        self.ctx.disable(mgl.BLEND)

    def release(self) -> None:
        for objs in (self._vao, self._vbo, self._ibo):
            for o in objs.values():
                o.release()
        self.prog.release()
        self._fbos.clear()
