"""The SMP motion representation: one feature function for mocap and for simulation.

Architecture: ``window_features`` takes world-frame body states of a window of frames
(positions, rotations, root linear and angular velocity) and returns per-frame features
expressed in the heading frame of the window's last frame. Mocap reaches it through
forward kinematics (``motion_windows``); the simulator reaches it through MuJoCo's
``xpos``/``xquat``/``qvel`` (``core.sim``). The prior therefore judges simulated and
captured motion with the same numbers. ``FeatureLayout`` names every channel, so body
group masks and the viewer's per-body heat colouring can find their slices.

Per frame t (114 numbers for the humanoid), in order:
  root_pos (3)   root_t - root_last in the last frame's heading frame, z = root height at t
  root_rot (6)   tan-norm of heading_inv(last) * q_root_t
  joint_rot (6J) tan-norm of each non-root body's rotation relative to its parent
  key_pos (3K)   key body positions relative to that frame's root, heading_inv(last)
  root_vel (3)   root linear velocity, heading_inv(last)
  root_ang (3)   root angular velocity, heading_inv(last)

That is the "heading" frame of the task envs. The reference's single-clip imitation instead uses
the "world" frame (its ``global_obs``): the same channels with no heading rotation, so the root
rotation and every vector keep their world axes (positions still relative to the last root, z
absolute). A clip that passes through a vertical pelvis (a backflip) has no steady heading: the
heading frame turns by ~100 degrees between two frames there, and the world frame does not.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.character.humanoid import CharacterSpec
from core.character.kinematics import local_rotations
from core.errors import ConfigError, DataError, MismatchError
from core.geom import quat

WINDOW = 10
FEATURE_FPS = 30.0
LAYOUT_VERSION = 1
MAX_CHANNELS = 100_000  # per frame; the humanoid has 114: a header beyond this is damaged, not a character
FRAMES = ("heading", "world")


@dataclass(frozen=True)
class FeatureLayout:
    """Names and slices of the per-frame feature channels."""

    character_id: str
    window: int
    fps: float
    blocks: tuple[tuple[str, int, int], ...]  # (name, start, size) per frame
    version: int = LAYOUT_VERSION
    frame: str = "heading"  # the axes of the window's vectors: one of FRAMES

    @property
    def per_frame(self) -> int:
        return max((s + k for _, s, k in self.blocks), default=0)  # 0: an empty layout fits no denoiser

    @property
    def size(self) -> int:
        return self.per_frame * self.window

    def slice(self, name: str) -> slice:
        for n, s, k in self.blocks:
            if n == name:
                return slice(s, s + k)
        raise KeyError(f"no feature block {name!r}; blocks: {[b[0] for b in self.blocks]}")

    def to_dict(self) -> dict:
        return {"character_id": self.character_id, "window": self.window, "fps": self.fps,
                "blocks": [list(b) for b in self.blocks], "version": self.version, "frame": self.frame}

    @classmethod
    def from_dict(cls, d: dict) -> "FeatureLayout":
        """The layout a checkpoint's header describes; ValueError says what is wrong with it (windows of
        1..1000 frames at a finite positive rate, blocks that name every channel from 0 without gaps)."""
        layout = cls(character_id=str(d["character_id"]), window=int(d["window"]), fps=float(d["fps"]),
                     blocks=tuple((str(n), int(s), int(k)) for n, s, k in d["blocks"]),
                     version=int(d.get("version", LAYOUT_VERSION)),
                     frame=check_frame(d.get("frame", "heading")))  # written before frames existed: heading
        if not 1 <= layout.window <= 1000:
            raise ValueError(f"layout window must be 1..1000 frames, got {layout.window}")
        if not (np.isfinite(layout.fps) and layout.fps > 0):
            raise ValueError(f"layout fps must be a positive number, got {layout.fps}")
        if not layout.blocks:
            raise ValueError("layout has no feature blocks")
        for name, start, size in layout.blocks:  # blocks may nest (joint_rot holds the joint:* blocks)
            if start < 0 or size < 1 or start + size > MAX_CHANNELS:
                raise ValueError(f"layout block {name!r} starts at {start} with {size} channels; expected a start "
                                 f">= 0, at least 1 channel and an end within {MAX_CHANNELS} channels")
        covered = np.zeros(layout.per_frame, dtype=bool)
        for _, start, size in layout.blocks:
            covered[start:start + size] = True
        if not covered.all():
            raise ValueError(f"layout blocks leave channel {int(np.argmin(covered))} of {layout.per_frame} unnamed")
        return layout

    def check_matches(self, other: "FeatureLayout", what: str = "prior") -> None:
        """Raise MismatchError saying which property differs."""
        for attr in ("character_id", "window", "fps", "blocks", "version", "frame"):
            a, b = getattr(self, attr), getattr(other, attr)
            if a != b:
                raise MismatchError(f"the {what} was built for feature {attr} {a!r}, but this setup uses {b!r}")

    def group_mask(self, spec: CharacterSpec, groups: tuple[str, ...] | list[str]) -> np.ndarray:
        """Per-frame boolean mask of the channels that belong to the given body groups.

        The group "root" selects the root position, rotation and velocities; a body group
        selects its bodies' joint rotations and key-body positions.
        """
        mask = np.zeros(self.per_frame, dtype=bool)
        for g in groups:
            if g == "root":
                for name in ("root_pos", "root_rot", "root_vel", "root_ang"):
                    mask[self.slice(name)] = True
                continue
            for body in spec.group_bodies(g):
                b = spec.body_index(body)
                if b == 0:
                    for name in ("root_pos", "root_rot", "root_vel", "root_ang"):
                        mask[self.slice(name)] = True
                    continue
                mask[self.slice(f"joint:{body}")] = True
                if body in spec.key_bodies:
                    mask[self.slice(f"key:{body}")] = True
        return mask

    def body_channels(self, spec: CharacterSpec) -> list[np.ndarray]:
        """For each body, the per-frame channel indices that describe it (heat colouring)."""
        out = []
        for b, body in enumerate(spec.body_names):
            idx: list[int] = []
            if b == 0:
                for name in ("root_pos", "root_rot", "root_vel", "root_ang"):
                    idx += list(range(*self.slice(name).indices(self.per_frame)))
            else:
                idx += list(range(*self.slice(f"joint:{body}").indices(self.per_frame)))
                if body in spec.key_bodies:
                    idx += list(range(*self.slice(f"key:{body}").indices(self.per_frame)))
            out.append(np.array(idx, dtype=int))
        return out


def check_frame(frame) -> str:
    if frame not in FRAMES:
        raise ConfigError(f'frame must be "heading" or "world" (the axes of the feature vectors), got {frame!r}')
    return frame


def feature_layout(spec: CharacterSpec, window: int = WINDOW, fps: float = FEATURE_FPS,
                   frame: str = "heading") -> FeatureLayout:
    blocks: list[tuple[str, int, int]] = []
    at = 0

    def add(name: str, size: int) -> None:
        nonlocal at
        blocks.append((name, at, size))
        at += size

    add("root_pos", 3)
    add("root_rot", 6)
    # Per-body joint blocks are contiguous; "joint_rot" is their union.
    start = at
    for body in spec.body_names[1:]:
        add(f"joint:{body}", 6)
    joints = (start, at - start)
    kstart = at
    for body in spec.key_bodies:
        add(f"key:{body}", 3)
    keys = (kstart, at - kstart)
    add("root_vel", 3)
    add("root_ang", 3)
    blocks += [("joint_rot", *joints), ("key_pos", *keys)]  # unions of the per-body blocks
    return FeatureLayout(spec.character_id, window, float(fps), tuple(blocks), frame=check_frame(frame))


def window_features(
    spec: CharacterSpec,
    body_pos: np.ndarray,
    body_rot: np.ndarray,
    root_vel: np.ndarray,
    root_ang: np.ndarray,
    frame: str = "heading",
) -> np.ndarray:
    """Features of windows of frames, in the last frame's heading frame or in world axes (``frame``).

    Inputs are world-frame, with the window axis second to last before the body axis:
    ``body_pos (..., W, B, 3)``, ``body_rot (..., W, B, 4)``, ``root_vel (..., W, 3)``,
    ``root_ang (..., W, 3)``. Returns ``(..., W, C)``.
    """
    root_p = body_pos[..., 0, :]  # (..., W, 3)
    root_q = body_rot[..., 0, :]
    last_q = root_q[..., -1:, :]  # (..., 1, 4)
    if check_frame(frame) == "world":
        hinv = np.broadcast_to(quat.identity(), root_q.shape)
    else:
        hinv = np.broadcast_to(quat.heading_inv_quat(last_q), root_q.shape)  # (..., W, 4)

    rel = root_p - root_p[..., -1:, :]
    rp = quat.rotate(hinv, rel)
    rp[..., 2] = root_p[..., 2]
    rr = quat.to_tan_norm(quat.mul(hinv, root_q))
    jr = quat.to_tan_norm(local_rotations(spec, body_rot))  # (..., W, J, 6)
    keys = spec.key_body_indices
    kp = body_pos[..., keys, :] - root_p[..., None, :]
    kp = quat.rotate(np.broadcast_to(hinv[..., None, :], kp.shape[:-1] + (4,)), kp)
    rv = quat.rotate(hinv, root_vel)
    ra = quat.rotate(hinv, root_ang)
    lead = body_pos.shape[:-2]
    return np.concatenate(
        [rp, rr, jr.reshape(lead + (-1,)), kp.reshape(lead + (-1,)), rv, ra], axis=-1
    ).astype(np.float64, copy=False)


def motion_frame_states(motion, spec: CharacterSpec, fps: float = FEATURE_FPS):
    """Body states and root velocities of every frame of a clip at the feature rate."""
    m = motion.resampled(fps)
    bp, br = m.body_states(spec)
    return bp, br, m.root_velocity(), m.root_angular_velocity()


def motion_windows(motion, spec: CharacterSpec, window: int = WINDOW, fps: float = FEATURE_FPS,
                   stride: int = 1, frame: str = "heading") -> np.ndarray:
    """All windows of a clip, ``(N, window, C)``; window k ends at frame k + window - 1."""
    bp, br, rv, ra = motion_frame_states(motion, spec, fps)
    T = bp.shape[0]
    if T < window:
        raise DataError(motion.meta.get("source", motion.name) or "<motion>",
                        f"the clip has {T} frames at {fps:g} Hz, fewer than one window of {window}")
    ends = np.arange(window - 1, T, stride)
    idx = ends[:, None] + np.arange(-window + 1, 1)[None, :]
    return window_features(spec, bp[idx], br[idx], rv[idx], ra[idx], frame)


@dataclass
class FeatureNormalizer:
    """Per-channel mean and std shared by all frames of a window; std floored at ``std_min``."""

    mean: np.ndarray
    std: np.ndarray

    STD_MIN = 0.2

    @classmethod
    def fit(cls, windows: np.ndarray, std_min: float = STD_MIN) -> "FeatureNormalizer":
        flat = windows.reshape(-1, windows.shape[-1])
        if not np.isfinite(flat).all():
            raise DataError(None, "feature windows contain NaN or infinity; cannot fit a normalizer")
        return cls(mean=flat.mean(axis=0), std=np.maximum(flat.std(axis=0), std_min))

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.std

    def denormalize(self, x: np.ndarray) -> np.ndarray:
        return x * self.std + self.mean
