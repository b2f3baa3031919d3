"""The BVH data model: a parsed clip (:class:`BvhClip`) and its hierarchy (:class:`BvhSkeleton`).

A :class:`BvhSkeleton` is the joint tree of a BVH ``HIERARCHY`` (names, parents, OFFSETs,
per-joint channel lists, End Site offsets); a :class:`BvhClip` is that skeleton with a frame
time and the raw per-frame channel values of the ``MOTION`` section, and turns them into
local and world joint transforms.  Both are immutable and their arrays are read-only.  The
parser that builds them from text is :mod:`core.motion.bvh`.

Conventions
-----------
* Values are kept in the file's units (centimetres, inches, ...) and the file's world axes.
* Quaternions are ``(w, x, y, z)``, Hamilton convention, rotating column vectors
  (``v' = q v q*``).
* Rotation channels are degrees and are applied in the order listed, as intrinsic
  rotations: ``CHANNELS 3 Zrotation Xrotation Yrotation`` gives ``R = Rz @ Rx @ Ry``.
* Position channels replace the matching component of the joint's ``OFFSET`` (usually only
  the root has them; any joint may, and they may come before or after the rotations).
* Joints are numbered in file order (depth first), so a joint's parent always has a smaller
  index; ``End Site`` blocks are not joints, their offsets are kept in
  ``BvhSkeleton.end_sites``.
* The frame columns follow joint order, and within a joint the order of its ``CHANNELS``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.geom import quat
from core.motion import bvh_pose

__all__ = [
    "BvhSkeleton",
    "BvhClip",
    "rest_global_positions",
    "CHANNEL_NAMES",
]

#: The six channel names BVH knows, in their canonical spelling.
CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")


def _frozen_array(a, dtype=np.float64) -> np.ndarray:
    """A read-only float array; an array that is already read-only is kept, not copied."""
    if isinstance(a, np.ndarray) and a.dtype == dtype and not a.flags.writeable:
        return a
    arr = np.array(a, dtype=dtype, copy=True)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class BvhSkeleton:
    """A BVH hierarchy.

    ``names``: joints in file order (End Sites excluded); ``parents``: parent index per joint,
    -1 for a root; ``offsets``: (J, 3) OFFSETs in file units; ``channels``: per joint its
    channel names in file order (canonical spelling, e.g. ``"Zrotation"``); ``end_sites``:
    joint index -> (3,) End Site offset.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        parents = tuple(int(p) for p in self.parents)
        channels = tuple(tuple(str(c) for c in ch) for ch in self.channels)
        offsets = _frozen_array(self.offsets)
        j = len(names)
        if offsets.shape != (j, 3):
            raise ValueError(f"offsets must have shape ({j}, 3), got {offsets.shape}")
        if len(parents) != j or len(channels) != j:
            raise ValueError("names, parents and channels must have one entry per joint")
        for i, p in enumerate(parents):
            if not -1 <= p < i:
                raise ValueError(f"joint {i} has parent {p}; parents must precede children")
        for ch in channels:
            for c in ch:
                if c not in CHANNEL_NAMES:
                    raise ValueError(f"unknown channel name {c!r}")
        ends = {}
        for k, v in dict(self.end_sites).items():
            k = int(k)
            if not 0 <= k < j:
                raise ValueError(f"end site attached to unknown joint {k}")
            v = _frozen_array(v)
            if v.shape != (3,):
                raise ValueError("end site offsets must have shape (3,)")
            ends[k] = v
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "channels", channels)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "end_sites", ends)
        starts, n = [], 0
        for ch in channels:
            starts.append(n)
            n += len(ch)
        object.__setattr__(self, "_starts", tuple(starts))
        object.__setattr__(self, "_num_channels", n)

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def num_channels(self) -> int:
        """Total channels, i.e. values per frame line."""
        return self._num_channels  # type: ignore[attr-defined]

    @property
    def channel_starts(self) -> tuple[int, ...]:
        """Per joint, the column of its first channel in a frame row."""
        return self._starts  # type: ignore[attr-defined]

    def index(self, name: str) -> int:
        """The index of the joint called ``name`` (ValueError if there is none)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"no joint named {name!r}") from None

    def children(self, j: int) -> tuple[int, ...]:
        return tuple(i for i, p in enumerate(self.parents) if p == j)

    def channel_label(self, column: int) -> str:
        """``"Joint.Channel"`` for a frame column (for messages)."""
        for j in range(self.num_joints - 1, -1, -1):
            if self._starts[j] <= column and self.channels[j]:  # type: ignore[attr-defined]
                k = column - self._starts[j]  # type: ignore[attr-defined]
                if k < len(self.channels[j]):
                    return f"{self.names[j]}.{self.channels[j][k]}"
        return f"column {column + 1}"


@dataclass(frozen=True, eq=False)
class BvhClip:
    """A parsed BVH file: skeleton, frame time (seconds) and raw frame values.

    ``frames`` is (T, skeleton.num_channels), float64, exactly as written in the file
    (degrees for rotations, file units for positions).
    """

    source: str
    skeleton: BvhSkeleton
    frame_time: float
    frames: np.ndarray

    def __post_init__(self) -> None:
        frames = _frozen_array(self.frames)
        if frames.ndim != 2 or frames.shape[1] != self.skeleton.num_channels:
            raise ValueError(
                f"frames must have shape (T, {self.skeleton.num_channels}), got {frames.shape}"
            )
        ft = float(self.frame_time)
        if not (np.isfinite(ft) and ft > 0):
            raise ValueError(f"frame_time must be positive and finite, got {ft}")
        object.__setattr__(self, "frames", frames)
        object.__setattr__(self, "frame_time", ft)
        object.__setattr__(self, "source", str(self.source))

    # -- timing ------------------------------------------------------------------------
    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time`` (not rounded: 0.0333333 gives 30.00003)."""
        return 1.0 / self.frame_time

    @property
    def num_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def duration(self) -> float:
        """``num_frames * frame_time`` seconds (each frame lasts one frame time)."""
        return self.num_frames * self.frame_time

    # -- channels -> transforms ----------------------------------------------------------
    def local_rotations(self) -> np.ndarray:
        """(T, J, 4) local rotation quaternions (w, x, y, z) from the rotation channels.

        Rotations compose in listed order as intrinsic rotations; joints without rotation
        channels get the identity.
        """
        return np.ascontiguousarray(bvh_pose.local_rotations_cm(self).transpose(2, 1, 0))

    def local_translations(self) -> np.ndarray:
        """(T, J, 3) local translations: the OFFSET, with position channels replacing the
        components they carry."""
        return np.ascontiguousarray(bvh_pose.local_translations_cm(self).transpose(2, 1, 0))

    def global_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions (T, J, 3) and rotations (T, J, 4) of every joint, in the file's
        world frame and units."""
        gp, gq = bvh_pose.forward_kinematics_cm(
            self.skeleton.parents, bvh_pose.local_translations_cm(self), bvh_pose.local_rotations_cm(self)
        )
        return (np.ascontiguousarray(gp.transpose(2, 1, 0)),
                np.ascontiguousarray(gq.transpose(2, 1, 0)))

    def end_site_positions(self) -> dict[int, np.ndarray]:
        """Joint index -> (T, 3) world position of that joint's End Site."""
        pos, rot = self.global_transforms()
        return {
            j: pos[:, j] + quat.rotate(rot[:, j], np.broadcast_to(off, (self.num_frames, 3)))
            for j, off in self.skeleton.end_sites.items()
        }


def rest_global_positions(skeleton: BvhSkeleton) -> np.ndarray:
    """(J, 3) world positions of the joints with every rotation zero and every translation
    equal to its OFFSET (the hierarchy as written)."""
    off = np.asarray(skeleton.offsets, dtype=np.float64)
    out = np.zeros_like(off)
    for j, p in enumerate(skeleton.parents):
        out[j] = off[j] if p < 0 else out[p] + off[j]
    return out
