"""Offscreen rendering of motion clips with MuJoCo's own renderer: frames, videos, contact sheets.

Architecture: this module owns the *look* of the character scene (``scene_model``: sky,
colours, lights, offscreen buffer size) and the camera presets (``TRACK``, ``SIDE``),
so the Qt viewer (viewers/mujoco_view.py) and the headless renderer show the same picture.
Playback is kinematic: each frame a clip is sampled, turned into ``qpos`` and pushed through
``mj_kinematics``; no physics runs and no simulation state is kept here.

GL backend: ``mujoco`` picks its offscreen GL platform from ``MUJOCO_GL`` once, when it is
first imported. With no X display the default (GLFW) cannot open a context, so when
``MUJOCO_GL`` is unset and ``DISPLAY`` is empty we choose EGL (headless Mesa or a GPU
driver). With a display we keep MuJoCo's default (GLFW, a hidden window): it is GLX like
Qt's own contexts, so an export can run in the studio's process; with MUJOCO_GL=egl there,
eglMakeCurrent fails (EGL_BAD_ACCESS) while Qt's GLX context is current. This only works if nothing imported
``mujoco`` before this module; if something did, ``_make_renderer`` tries what MuJoCo
chose and then falls back to EGL and OSMesa before giving up with a clear error.
"""
from __future__ import annotations

import os
import sys

if "mujoco" not in sys.modules and not os.environ.get("MUJOCO_GL") and not os.environ.get("DISPLAY") \
        and sys.platform.startswith("linux"):
    os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable, Iterable, Iterator, Sequence  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from core.character.humanoid import CharacterSpec, humanoid  # noqa: E402
from core.character.mujoco_pose import pose_to_qpos  # noqa: E402
from core.errors import SMPError  # noqa: E402
from core.files import make_folder  # noqa: E402
from core.motion.motion import Motion  # noqa: E402

# --- the look of the scene ------------------------------------------------------------------

# Trunk warm orange; right limbs red, left limbs blue, so a viewer can tell the legs apart
# (and spot a left/right mix-up in a conversion) against the grey checker floor.
TRUNK_RGBA = (0.93, 0.56, 0.20, 1.0)
RIGHT_RGBA = (0.84, 0.22, 0.18, 1.0)
LEFT_RGBA = (0.20, 0.45, 0.86, 1.0)
SKY_TOP = (0.55, 0.70, 0.88)
SKY_BOTTOM = (0.93, 0.95, 0.98)
MAX_OFFSCREEN = (1920, 1080)  # offscreen buffer allocated for the compiled scene model

CAMERAS = ("track", "side")


def _limb_side(name: str) -> str:
    if name.startswith("right_"):
        return "right"
    if name.startswith("left_"):
        return "left"
    return "trunk"


def scene_model(spec: CharacterSpec | None = None, offscreen: tuple[int, int] = MAX_OFFSCREEN) -> mujoco.MjModel:
    """The character's MJCF compiled for viewing: gradient sky, coloured limbs, a large offscreen buffer.

    The body tree, joints and qpos layout are exactly the character's, so any ``qpos`` of the
    character (from a clip or the simulator) can be shown on this model.
    """
    spec = spec or humanoid()
    s = mujoco.MjSpec.from_file(str(spec.mjcf_path))
    s.add_texture(name="viewer_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                  builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=list(SKY_TOP), rgb2=list(SKY_BOTTOM),
                  width=256, height=256)
    colours = {"trunk": TRUNK_RGBA, "right": RIGHT_RGBA, "left": LEFT_RGBA}
    for side, rgba in colours.items():
        s.add_material(name=f"viewer_{side}", rgba=list(rgba), specular=0.3, shininess=0.4)
    body_names = set(spec.body_names)
    for g in s.geoms:
        if g.name in body_names or g.parent.name in body_names:
            g.material = f"viewer_{_limb_side(g.parent.name or g.name)}"
    s.visual.global_.offwidth = max(int(offscreen[0]), int(s.visual.global_.offwidth))
    s.visual.global_.offheight = max(int(offscreen[1]), int(s.visual.global_.offheight))
    # The MJCF's world-fixed sun casts shadows only near the origin, and on Mesa's llvmpipe they
    # break up into acne; it stays as a fill light without shadows, and a spot light that keeps
    # a fixed offset from the character's centre of mass casts a clean shadow under the feet
    # wherever the clip goes.
    for light in s.lights:
        light.castshadow = False
        light.diffuse = [0.6 * c for c in light.diffuse]
    s.visual.headlight.ambient = [0.3, 0.3, 0.3]
    s.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    s.body(spec.body_names[0]).add_light(
        name="viewer_key", type=mujoco.mjtLightType.mjLIGHT_SPOT, mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM,
        pos=[-1.0, -1.0, 4.0], dir=[1.0, 1.0, -4.0], cutoff=40.0, exponent=1.0,
        diffuse=[0.4, 0.4, 0.4], specular=[0.2, 0.2, 0.2], castshadow=True)
    return s.compile()


# --- cameras ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraPreset:
    """A free camera described by where it looks from, relative to a point it follows."""

    azimuth: float  # degrees; MuJoCo looks along (cos az, sin az) so 90 looks toward +y
    elevation: float  # degrees, negative looks down
    distance: float  # metres

    def camera(self, lookat: Sequence[float]) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = lookat
        cam.azimuth, cam.elevation, cam.distance = self.azimuth, self.elevation, self.distance
        return cam


# The character walks along +x by convention: looking toward +y (az 90) sees its right side with
# +x to screen right; az 125 moves the camera round to the front-right.
TRACK = CameraPreset(azimuth=125.0, elevation=-14.0, distance=3.6)
SIDE = CameraPreset(azimuth=90.0, elevation=-6.0, distance=3.0)


def travel_azimuth(motion: Motion) -> float:
    """Azimuth (degrees) of a camera looking at the clip from its right side, across its travel.

    Uses the net horizontal displacement, or the initial facing when the clip stays in place.
    """
    d = motion.root_pos[-1, :2] - motion.root_pos[0, :2]
    if float(np.hypot(*d)) > 0.3:
        heading = float(np.arctan2(d[1], d[0]))
    else:
        w, x, y, z = motion.root_rot[0]
        fwd = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z)])  # root +x axis in the world
        heading = float(np.arctan2(fwd[1], fwd[0]))
    return float(np.degrees(heading)) + 90.0


def smoothed_lookat(root_pos: np.ndarray, fps: float, seconds: float = 0.4) -> np.ndarray:
    """Camera targets that follow the root horizontally without its stride-by-stride sway.

    Horizontal position is a moving average over ``seconds``; height is fixed at the
    clip's median root height (minus a little, to centre the whole body).
    """
    T = root_pos.shape[0]
    k = max(1, int(round(seconds * fps)))
    pad = np.concatenate([np.repeat(root_pos[:1], k, 0), root_pos, np.repeat(root_pos[-1:], k, 0)])
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    xy = np.stack([np.convolve(pad[:, i], kernel, mode="same")[k:k + T] for i in range(2)], axis=1)
    z = np.full((T, 1), max(0.3, float(np.median(root_pos[:, 2])) - 0.1))
    return np.concatenate([xy, z], axis=1)


# --- the renderer -------------------------------------------------------------------------------

_working_context: type | None = None  # the GL context class that last worked in this process


def _checked_context(cls: type) -> type:
    """``cls`` that raises when it got no context (GLFW only warns and leaves a null window,
    and MuJoCo then aborts the process in ``MjrContext``)."""

    class Checked(cls):  # type: ignore[misc, valid-type]
        def __init__(self, max_width: int, max_height: int) -> None:
            super().__init__(max_width, max_height)
            if hasattr(self, "_context") and not self._context:
                raise RuntimeError(f"{cls.__module__} opened no GL context")

    Checked.__name__ = f"Checked{cls.__name__}"
    return Checked


def _context_candidates(chosen: type) -> Iterator[tuple[str, type | None]]:
    """MuJoCo's chosen GL context class first (unless it is GLFW with no display), then EGL, then OSMesa.

    Lazily: importing ``mujoco.egl`` switches PyOpenGL to EGL for the whole process, so the
    fallbacks are imported only when the ones before them failed.
    """
    headless = sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if not (headless and chosen.__module__.startswith("mujoco.glfw")):
        yield chosen.__module__, chosen
    for backend in ("egl", "osmesa"):
        if chosen.__module__ == f"mujoco.{backend}":
            continue
        try:
            mod = __import__(f"mujoco.{backend}", fromlist=["GLContext"])
        except Exception as exc:  # missing libEGL / libOSMesa, or PyOpenGL bound to another platform
            yield f"{backend} ({type(exc).__name__}: {exc})", None
            continue
        yield backend, mod.GLContext


def _make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """``mujoco.Renderer`` on the first GL platform that works here (see the module docstring)."""
    global _working_context
    from mujoco.rendering.classic import gl_context

    chosen = gl_context.GLContext
    candidates = [("cached", _working_context)] if _working_context else _context_candidates(chosen)
    errors = []
    for name, cls in candidates:
        if cls is None:
            errors.append(name)
            continue
        gl_context.GLContext = _checked_context(cls)  # Renderer looks this up per construction
        try:
            r = mujoco.Renderer(model, height=height, width=width)
            _working_context = cls
            return r
        except Exception as exc:
            errors.append(f"{name}: {exc}")
        finally:
            gl_context.GLContext = chosen
    raise SMPError("MuJoCo could not create an offscreen GL context (" + "; ".join(errors) + "). "
                   "Set MUJOCO_GL=egl (headless) or run under an X display (xvfb-run), and install "
                   "Mesa's EGL/GL libraries (Debian: libegl1 libgl1-mesa-dri).")


class ClipRenderer:
    """Draws poses of one character with MuJoCo's renderer at a fixed image size."""

    def __init__(self, width: int, height: int, spec: CharacterSpec | None = None, shadows: bool = True,
                 model: mujoco.MjModel | None = None) -> None:
        self.spec = spec or humanoid()
        if model is None:
            model = scene_model(self.spec, offscreen=(max(width, MAX_OFFSCREEN[0]), max(height, MAX_OFFSCREEN[1])))
        self.model = model
        self.data = mujoco.MjData(model)
        self.renderer = _make_renderer(model, height, width)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = bool(shadows)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False

    def render_qpos(self, qpos: np.ndarray, camera: mujoco.MjvCamera,
                    overlay: Callable[[mujoco.MjvScene], object] | None = None) -> np.ndarray:
        """An (H, W, 3) uint8 image of the character in pose ``qpos``; ``overlay(scene)`` may add
        geoms (task markers) after the model's own, as in the Qt viewer."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)  # subtree_com, which the key light follows
        mujoco.mj_camlight(self.model, self.data)  # light positions/directions; without it lights are dark
        self.renderer.update_scene(self.data, camera=camera)
        if overlay is not None:
            overlay(self.renderer.scene)
        return self.renderer.render().copy()

    def clip_qpos(self, motion: Motion, times: np.ndarray) -> np.ndarray:
        pos, rot, jrot = motion.sample(times)
        return pose_to_qpos(self.spec, pos, rot, jrot, self.model.nq)

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> "ClipRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _camera_for(name: str, lookat: np.ndarray, side_azimuth: float) -> mujoco.MjvCamera:
    if name == "track":
        return CameraPreset(side_azimuth + (TRACK.azimuth - SIDE.azimuth), TRACK.elevation, TRACK.distance).camera(lookat)
    if name == "side":
        return CameraPreset(side_azimuth, SIDE.elevation, SIDE.distance).camera(lookat)
    raise ValueError(f"unknown camera {name!r}; choose one of {', '.join(CAMERAS)}")


def render_frames(motion: Motion, times: np.ndarray, width: int = 640, height: int = 480, camera: str = "track",
                  shadows: bool = True, renderer: ClipRenderer | None = None) -> Iterable[np.ndarray]:
    """Yield one RGB image per time in ``times`` (seconds), with a camera that follows the root."""
    if camera not in CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; choose one of {', '.join(CAMERAS)}")
    own = renderer is None
    r = renderer or ClipRenderer(width, height, shadows=shadows)
    try:
        qpos = r.clip_qpos(motion, times)
        fps = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else motion.fps
        lookat = smoothed_lookat(qpos[:, 0:3], fps)
        az = travel_azimuth(motion)
        for q, la in zip(qpos, lookat):
            yield r.render_qpos(q, _camera_for(camera, la, az))
    finally:
        if own:
            r.close()


MAX_SIDE = 8192  # pixels: beyond it an offscreen buffer fails on most GL drivers
MAX_RENDER_FPS = 1000.0
MAX_RENDER_SECONDS = 3600.0  # an hour of frames is already 108,000 images at 30 fps


def render_motion(motion: Motion, out: Path, width: int = 640, height: int = 480, fps: float = 30,
                  seconds: float | None = None, camera: str = "track") -> Path:
    """Render ``motion`` kinematically on the humanoid and write it to ``out``.

    ``out`` is a folder (``frame_0000.png`` ...), a ``.mp4`` video, or a ``.png`` contact
    sheet (one row of evenly spaced frames). ``seconds`` defaults to the clip's length;
    wrap clips may run longer (they repeat, moving forward). Returns ``out``.
    """
    out = Path(out)
    if camera not in CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; choose one of {', '.join(CAMERAS)}")
    if not (0 < width <= MAX_SIDE and 0 < height <= MAX_SIDE):
        raise SMPError(f"--width and --height must be 1..{MAX_SIDE} pixels, got {width}x{height}")
    if not (np.isfinite(fps) and 0 < fps <= MAX_RENDER_FPS):
        raise SMPError(f"--fps must be a frame rate in (0, {MAX_RENDER_FPS:g}] Hz, got {fps}")
    seconds = motion.duration if seconds is None else float(seconds)
    if not (np.isfinite(seconds) and 0 <= seconds <= MAX_RENDER_SECONDS):
        raise SMPError(f"--seconds must be a length in 0..{MAX_RENDER_SECONDS:g} s, got {seconds}")
    n = max(1, int(np.floor(seconds * fps + 1e-6)) + 1)
    times = np.arange(n) / fps
    suffix = out.suffix.lower()
    if suffix == ".png":
        return contact_sheet([(motion.name or out.stem, motion)], out, frames_per_row=8, seconds=seconds)
    if suffix == ".mp4":
        from viewers.video import VideoWriter

        make_folder(out.parent)
        with VideoWriter(out, fps=fps) as writer:  # atomic: an interrupted render leaves no half file
            for img in render_frames(motion, times, width, height, camera):
                writer.write(img)
        return out
    if suffix:
        raise SMPError(f"--out {out}: unknown output type {suffix!r}; give a folder, a .mp4 or a .png")
    from PIL import Image

    make_folder(out)
    for i, img in enumerate(render_frames(motion, times, width, height, camera)):
        Image.fromarray(img).save(out / f"frame_{i:04d}.png")
    return out


# --- contact sheets -----------------------------------------------------------------------------

def _font(size: int):
    from PIL import ImageFont

    for name in ("DejaVuSans-Bold.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans-Bold.ttf"):
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            pass
    return ImageFont.load_default(size=size)


def contact_sheet(motions: list[tuple[str, Motion]], out_png: Path, frames_per_row: int = 8,
                  cell_width: int = 200, cell_height: int = 260, seconds: float | None = None,
                  shadows: bool = True) -> Path:
    """One row per motion of ``frames_per_row`` evenly spaced frames, seen from the side.

    Each cell's camera looks across the clip's direction of travel from its right side and
    follows the root, so the gait reads left to right; the row is labelled with its name and
    each cell with its time. ``seconds`` defaults to each clip's own length.
    """
    from PIL import Image, ImageDraw

    if not motions:
        raise SMPError("contact_sheet needs at least one motion")
    out_png = Path(out_png)
    label_h, pad = 30, 4
    W = frames_per_row * (cell_width + pad) + pad
    H = len(motions) * (cell_height + label_h + pad) + pad
    sheet = Image.new("RGB", (W, H), (250, 250, 250))
    draw = ImageDraw.Draw(sheet)
    title, small = _font(18), _font(12)
    with ClipRenderer(cell_width, cell_height, shadows=shadows) as r:
        for row, (name, m) in enumerate(motions):
            span = m.duration if seconds is None else float(seconds)
            # Evenly spaced over [0, span): the last frame of a loop equals the first.
            times = np.arange(frames_per_row) * (span / frames_per_row) if m.loop == "wrap" \
                else np.linspace(0.0, span, frames_per_row)
            qpos = r.clip_qpos(m, times)
            az = travel_azimuth(m)
            z = max(0.3, float(np.median(r.clip_qpos(m, np.linspace(0, m.duration, 16))[:, 2])) - 0.1)
            y0 = pad + row * (cell_height + label_h + pad)
            draw.text((pad + 2, y0 + 4), f"{name}  ({m.duration:.2f} s, {m.fps:.4g} fps, {m.loop})",
                      fill=(20, 20, 20), font=title)
            for col, (t, q) in enumerate(zip(times, qpos)):
                cam = CameraPreset(az, SIDE.elevation, SIDE.distance).camera((q[0], q[1], z))
                img = Image.fromarray(r.render_qpos(q, cam))
                x0 = pad + col * (cell_width + pad)
                sheet.paste(img, (x0, y0 + label_h))
                draw.text((x0 + 4, y0 + label_h + 3), f"t={t:.2f}s", fill=(30, 30, 30), font=small)
    make_folder(out_png.parent)
    sheet.save(out_png)
    return out_png
