"""The canonical motion clip: root trajectory plus local joint rotations at a fixed rate.

Architecture: every loader (DeepMimic, BVH + retargeting, the project's own format)
produces a ``Motion`` for one character; everything downstream (features, the prior's
dataset, reference state init, the viewer's ghost) consumes it. Velocities are derived,
never stored, so a clip cannot disagree with itself.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from core.character.humanoid import CHARACTER_ID, CharacterSpec
from core.character.kinematics import foot_bottom_heights, forward_kinematics
from core.errors import DataError
from core.geom import quat

LOOP_MODES = ("wrap", "clamp")
FPS_RANGE = (1.0, 10_000.0)  # mocap is 24-480 Hz; a frame time of a second or a microsecond is a broken file
MAX_FRAMES = 1_000_000  # 9 hours at 30 Hz: a clip, or a resampling of one, beyond this would fill the memory


@dataclass(frozen=True)
class Motion:
    """A clip on one character.

    ``root_pos (T, 3)`` metres, Z-up; ``root_rot (T, 4)`` and ``joint_rot (T, J, 4)``
    quaternions (w, x, y, z), the latter relative to each body's parent, for bodies 1..J.
    """

    fps: float
    root_pos: np.ndarray
    root_rot: np.ndarray
    joint_rot: np.ndarray
    loop: str = "clamp"
    name: str = ""
    character_id: str = CHARACTER_ID
    meta: dict = field(default_factory=dict, compare=False)

    # --- checks -------------------------------------------------------------------------
    def validated(self, source: str | None = None) -> "Motion":
        """Return self after checking shapes and values; raise DataError naming the frame."""
        src = source or self.name or "<motion>"
        T = self.root_pos.shape[0] if self.root_pos.ndim == 2 else -1
        if T <= 0:
            raise DataError(src, "the clip has no frames")
        if self.root_pos.shape != (T, 3) or self.root_rot.shape != (T, 4) or self.joint_rot.ndim != 3 \
                or self.joint_rot.shape[0] != T or self.joint_rot.shape[2] != 4:
            raise DataError(src, f"inconsistent array shapes root_pos {self.root_pos.shape}, "
                                 f"root_rot {self.root_rot.shape}, joint_rot {self.joint_rot.shape}")
        if not (np.isfinite(self.fps) and FPS_RANGE[0] <= self.fps <= FPS_RANGE[1]):
            raise DataError(src, f"frame rate must be {FPS_RANGE[0]:g}-{FPS_RANGE[1]:g} Hz, got {self.fps:g} Hz "
                                 f"(a frame time of {1 / self.fps if self.fps else float('inf'):g} s)")
        joints = _joint_count(self.character_id)
        if joints is not None and self.joint_rot.shape[1] != joints:
            raise DataError(src, f"joint_rot holds {self.joint_rot.shape[1]} joints per frame, but the character "
                                 f"{self.character_id!r} has {joints}")
        if self.loop not in LOOP_MODES:
            raise DataError(src, f"loop mode must be one of {LOOP_MODES}, got {self.loop!r}")
        for label, arr in (("root position", self.root_pos), ("root rotation", self.root_rot),
                           ("joint rotation", self.joint_rot)):
            bad = ~np.isfinite(arr.reshape(T, -1)).all(axis=1)
            if bad.any():
                raise DataError(src, f"{label} is not finite (NaN or inf)", where=f"frame {int(np.argmax(bad))}")
        norms = np.linalg.norm(np.concatenate([self.root_rot[:, None], self.joint_rot], axis=1), axis=-1)
        bad = (np.abs(norms - 1.0) > 1e-3).any(axis=1)
        if bad.any():
            raise DataError(src, "a rotation is not a unit quaternion", where=f"frame {int(np.argmax(bad))}")
        return self

    # --- sizes --------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def duration(self) -> float:
        return (self.num_frames - 1) / self.fps

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    # --- derived velocities (forward differences; the last frame copies the one before) --
    def root_velocity(self) -> np.ndarray:
        return _forward_diff(self.root_pos) * self.fps

    def root_angular_velocity(self) -> np.ndarray:
        """World-frame angular velocity of the root."""
        if self.num_frames < 2:
            return np.zeros((self.num_frames, 3))
        dq = quat.mul(self.root_rot[1:], quat.conj(self.root_rot[:-1]))
        w = quat.to_expmap(dq) * self.fps
        return np.concatenate([w, w[-1:]], axis=0)

    def joint_angular_velocity(self) -> np.ndarray:
        """Each joint's angular velocity in its own (child) frame, ``(T, J, 3)``."""
        if self.num_frames < 2:
            return np.zeros(self.joint_rot.shape[:2] + (3,))
        dq = quat.mul(quat.conj(self.joint_rot[:-1]), self.joint_rot[1:])
        w = quat.to_expmap(dq) * self.fps
        return np.concatenate([w, w[-1:]], axis=0)

    # --- kinematics ---------------------------------------------------------------------
    def body_states(self, spec: CharacterSpec) -> tuple[np.ndarray, np.ndarray]:
        return forward_kinematics(spec, self.root_pos, self.root_rot, self.joint_rot)

    def foot_heights(self, spec: CharacterSpec) -> np.ndarray:
        """Lowest point of each foot per frame, ``(T, 2)``."""
        return foot_bottom_heights(spec, *self.body_states(spec))

    # --- sampling -----------------------------------------------------------------------
    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Root position, root rotation and joint rotations at ``times`` (seconds).

        Wrap clips repeat, carrying the root's horizontal displacement forward each cycle;
        clamp clips hold their first and last frames.
        """
        times = np.asarray(times, dtype=float)
        T = self.num_frames
        if T == 1:
            shape = times.shape
            return (np.broadcast_to(self.root_pos[0], shape + (3,)).copy(),
                    np.broadcast_to(self.root_rot[0], shape + (4,)).copy(),
                    np.broadcast_to(self.joint_rot[0], shape + self.joint_rot.shape[1:]).copy())
        length = self.duration
        cycles = np.zeros_like(times)
        if self.loop == "wrap":
            cycles = np.floor(times / length)
            local = times - cycles * length
        else:
            local = np.clip(times, 0.0, length)
        f = local * self.fps
        i0 = np.clip(np.floor(f).astype(int), 0, T - 2)
        a = np.clip(f - i0, 0.0, 1.0)
        i1 = i0 + 1
        pos = self.root_pos[i0] * (1 - a)[..., None] + self.root_pos[i1] * a[..., None]
        if self.loop == "wrap":
            shift = self.root_pos[-1] - self.root_pos[0]
            shift[2] = 0.0
            pos = pos + cycles[..., None] * shift
        rot = quat.slerp(self.root_rot[i0], self.root_rot[i1], a)
        jrot = quat.slerp(self.joint_rot[i0], self.joint_rot[i1], a[..., None])
        return pos, rot, jrot

    def resampled(self, fps: float = 30.0) -> "Motion":
        """The clip at a new frame rate, covering the same time span; DataError for a rate out of
        ``FPS_RANGE`` or a result longer than ``MAX_FRAMES``."""
        try:
            fps = float(fps)
        except (TypeError, ValueError):
            fps = float("nan")
        if not (np.isfinite(fps) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
            raise DataError(self.name or "<motion>", f"cannot resample to {fps} fps: the rate must be "
                                                     f"{FPS_RANGE[0]:g}-{FPS_RANGE[1]:g} Hz")
        if abs(fps - self.fps) < 1e-9:
            return self
        if self.duration * fps >= MAX_FRAMES:
            raise DataError(self.name or "<motion>", f"{self.duration:g} s at {fps:g} fps would be more than the "
                                                     f"{MAX_FRAMES} frames a clip may have")
        n = int(np.floor(self.duration * fps + 1e-3)) + 1
        t = np.arange(n) / fps
        pos, rot, jrot = self.sample(t)
        return replace(self, fps=float(fps), root_pos=pos, root_rot=rot, joint_rot=jrot)

    def sliced(self, start: int, stop: int | None = None) -> "Motion":
        s = slice(start, stop)
        return replace(self, root_pos=self.root_pos[s].copy(), root_rot=self.root_rot[s].copy(),
                       joint_rot=self.joint_rot[s].copy(), loop="clamp")

    # --- edits --------------------------------------------------------------------------
    def mirrored(self, spec: CharacterSpec) -> "Motion":
        """Left/right mirror image across the character's sagittal (x-z) plane."""
        flip_q = np.array([1.0, -1.0, 1.0, -1.0])  # M R M with M = diag(1, -1, 1)
        pos = self.root_pos * np.array([1.0, -1.0, 1.0])
        rot = self.root_rot * flip_q
        jrot = self.joint_rot * flip_q
        # Body b takes the rotation its mirror partner had (indices shifted past the root).
        order = spec.mirror_index[1:] - 1
        jrot = jrot[:, order]
        return replace(self, root_pos=pos, root_rot=rot, joint_rot=jrot, name=f"{self.name}_mirror" if self.name else "")

    def with_joint_offsets(self, offsets: np.ndarray) -> "Motion":
        """Every frame's local joint rotations composed with one constant rotation per joint
        (``offsets (J, 4)``, applied in the joint's own frame): the same motion as captured with
        another calibration of the markers, e.g. a foot that points a few degrees further out."""
        offsets = np.asarray(offsets, dtype=float)
        if offsets.shape != self.joint_rot.shape[1:]:
            raise ValueError(f"joint offsets must be {self.joint_rot.shape[1:]}, got {offsets.shape}")
        return replace(self, joint_rot=quat.normalize(quat.mul(self.joint_rot, offsets[None])))

    def floor_height(self, spec: CharacterSpec) -> float:
        """Where the clip's floor is: the median height of the lowest foot over the frames where
        that foot is planted (moving slower than 0.5 m/s), which ignores flight phases, heel
        strikes and the odd glitchy frame."""
        bp, br = self.body_states(spec)
        h = foot_bottom_heights(spec, bp, br)
        low_foot = np.argmin(h, axis=1)
        xy = bp[:, spec.foot_indices, :2]
        speed = np.linalg.norm(_forward_diff(xy), axis=-1) * self.fps
        low = h[np.arange(self.num_frames), low_foot]
        planted = speed[np.arange(self.num_frames), low_foot] < 0.5
        return float(np.median(low[planted])) if planted.sum() >= 3 else float(np.percentile(low, 2.0))

    def raised(self, dz: float) -> "Motion":
        pos = self.root_pos.copy()
        pos[:, 2] += dz
        return replace(self, root_pos=pos)

    def aligned_to_ground(self, spec: CharacterSpec) -> "Motion":
        """Shift the clip vertically so a planted foot rests on the floor (:meth:`floor_height`);
        frames that then sink are lifted by :meth:`without_floor_penetration`."""
        return self.raised(-self.floor_height(spec))

    def without_floor_penetration(self, spec: CharacterSpec) -> "Motion":
        """Lift the frames whose feet sink below the floor, smoothly, leaving the rest alone.

        Mocap often drives a heel into the floor at touchdown; a simulated foot cannot go
        there, so a prior trained on such frames would ask for the impossible.
        """
        low = self.foot_heights(spec).min(axis=1)
        lift = np.maximum(0.0, -low)
        if not lift.any():
            return self
        k = 2  # a max filter then a box filter of the same width keeps every peak fully lifted
        padded = np.pad(lift, k, mode="edge")
        wide = np.max(np.stack([padded[i:i + len(lift)] for i in range(2 * k + 1)]), axis=0)
        padded = np.pad(wide, k, mode="edge")
        smooth = np.mean(np.stack([padded[i:i + len(lift)] for i in range(2 * k + 1)]), axis=0)
        pos = self.root_pos.copy()
        pos[:, 2] += np.maximum(smooth, lift)
        return replace(self, root_pos=pos)

    def translated_to_origin(self) -> "Motion":
        """Move the first frame's root above the world origin (horizontal shift only)."""
        pos = self.root_pos.copy()
        pos[:, :2] -= pos[0, :2]
        return replace(self, root_pos=pos)


def _forward_diff(x: np.ndarray) -> np.ndarray:
    if x.shape[0] < 2:
        return np.zeros_like(x)
    d = x[1:] - x[:-1]
    return np.concatenate([d, d[-1:]], axis=0)


_JOINTS: dict[str, int] = {}


def _joint_count(character_id: str) -> int | None:
    """Joints per frame of a known character (the humanoid), None for one this build does not know."""
    if character_id != CHARACTER_ID:
        return None
    if character_id not in _JOINTS:
        from core.character.humanoid import humanoid

        _JOINTS[character_id] = humanoid().num_joints
    return _JOINTS[character_id]
