"""DeepMimic motion files (JSON text, 44 numbers a frame, Y-up) to and from ``Motion``.

DeepMimic's humanoid3d has the same skeleton as ours, so no retargeting is needed: only
the axes change, (x, y, z) -> (x, -z, y), which maps a quaternion (w, x, y, z) to
(w, x, -z, y) and a knee or elbow angle about DeepMimic's z to an angle about our -y.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from core.character.humanoid import CharacterSpec, humanoid
from core.errors import DataError
from core.files import atomic_write_text, read_json
from core.motion.motion import MAX_FRAMES, Motion  # MAX_FRAMES: an uneven clip put on a grid may not exceed it

FRAME_WIDTH = 44

# DeepMimic frame layout: (our body name, start column, "quat" | "angle").
_LAYOUT = (
    ("torso", 8, "quat"), ("head", 12, "quat"),
    ("right_thigh", 16, "quat"), ("right_shin", 20, "angle"), ("right_foot", 21, "quat"),
    ("right_upper_arm", 25, "quat"), ("right_lower_arm", 29, "angle"),
    ("left_thigh", 30, "quat"), ("left_shin", 34, "angle"), ("left_foot", 35, "quat"),
    ("left_upper_arm", 39, "quat"), ("left_lower_arm", 43, "angle"),
)


def _quat_dm_to_ours(q: np.ndarray) -> np.ndarray:
    return np.stack([q[..., 0], q[..., 1], -q[..., 3], q[..., 2]], axis=-1)


def _quat_ours_to_dm(q: np.ndarray) -> np.ndarray:
    return np.stack([q[..., 0], q[..., 1], q[..., 3], -q[..., 2]], axis=-1)


def load_deepmimic(path: str | Path, spec: CharacterSpec | None = None) -> Motion:
    path = Path(path)
    spec = spec or humanoid()
    doc = read_json(path, "DeepMimic motion file")
    if not isinstance(doc, dict) or "Frames" not in doc:
        raise DataError(path, "expected a JSON object with a 'Frames' list (DeepMimic motion format)")
    frames = doc["Frames"]
    if not isinstance(frames, list):
        raise DataError(path, "'Frames' must be a list of frames", where="field 'Frames'")
    if not frames:
        raise DataError(path, "the clip has no frames", where="field 'Frames'")
    loop = doc.get("Loop", "none")
    if loop not in ("wrap", "none"):
        raise DataError(path, f"'Loop' must be \"wrap\" or \"none\", got {loop!r}", where="field 'Loop'")
    for i, fr in enumerate(frames):
        if not isinstance(fr, list) or len(fr) != FRAME_WIDTH:
            n = len(fr) if isinstance(fr, list) else type(fr).__name__
            raise DataError(path, f"expected {FRAME_WIDTH} numbers per frame, got {n}", where=f"frame {i}")
        for v in fr:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise DataError(path, f"frame values must be numbers, found {v!r}", where=f"frame {i}")
    try:
        data = np.asarray(frames, dtype=float)
    except OverflowError:
        raise DataError(path, "a frame value is too large to be a number", where="field 'Frames'") from None
    bad = ~np.isfinite(data).all(axis=1)
    if bad.any():
        raise DataError(path, "the frame contains NaN or infinity", where=f"frame {int(np.argmax(bad))}")

    durations = data[:-1, 0] if len(data) > 1 else data[:, 0]
    if np.any(durations <= 0):
        i = int(np.argmax(durations <= 0))
        raise DataError(path, f"frame duration must be positive, got {durations[i]}", where=f"frame {i}")
    fps = 1.0 / float(np.median(durations))
    uneven = np.max(np.abs(durations - np.median(durations))) > 1e-3 * np.median(durations)

    T = len(data)
    root_pos = np.stack([data[:, 1], -data[:, 3], data[:, 2]], axis=-1)
    root_rot = _normalized(path, _quat_dm_to_ours(data[:, 4:8]), "root")
    joint_rot = np.zeros((T, spec.num_joints, 4))
    joint_rot[..., 0] = 1.0
    for body, col, kind in _LAYOUT:
        j = spec.body_index(body) - 1
        if kind == "quat":
            joint_rot[:, j] = _normalized(path, _quat_dm_to_ours(data[:, col:col + 4]), body)
        else:
            theta = data[:, col]  # about DeepMimic z = our -y
            joint_rot[:, j] = np.stack([np.cos(theta / 2), 0 * theta, -np.sin(theta / 2), 0 * theta], axis=-1)
    if uneven and T > 1:
        # A few DeepMimic clips hold a frame longer than the rest: put them on an even grid.
        times = np.concatenate([[0.0], np.cumsum(durations[: T - 1])])
        grid = times[-1] * fps
        if not np.isfinite(grid) or grid > MAX_FRAMES:
            raise DataError(path, f"the frame durations span {times[-1]:g} s at {fps:g} fps, more than the "
                                  f"{MAX_FRAMES} frames a clip may have", where="column 0 (frame durations)")
        root_pos, root_rot, joint_rot = _even_grid(times, fps, root_pos, root_rot, joint_rot)
    m = Motion(fps=fps, root_pos=root_pos, root_rot=root_rot, joint_rot=joint_rot,
               loop="wrap" if loop == "wrap" else "clamp", name=path.stem.replace("humanoid3d_", ""),
               character_id=spec.character_id, meta={"source": str(path), "format": "deepmimic"})
    return m.validated(str(path))


def save_deepmimic(motion: Motion, path: str | Path, spec: CharacterSpec | None = None) -> None:
    spec = spec or humanoid()
    T = motion.num_frames
    out = np.zeros((T, FRAME_WIDTH))
    out[:, 0] = motion.dt
    out[-1, 0] = 0.0
    p = motion.root_pos
    out[:, 1:4] = np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=-1)
    out[:, 4:8] = _quat_ours_to_dm(motion.root_rot)
    for body, col, kind in _LAYOUT:
        q = motion.joint_rot[:, spec.body_index(body) - 1]
        if kind == "quat":
            out[:, col:col + 4] = _quat_ours_to_dm(q)
        else:
            out[:, col] = -2.0 * np.arctan2(q[:, 2], q[:, 0])
    doc = {"Loop": "wrap" if motion.loop == "wrap" else "none", "Frames": out.tolist()}
    atomic_write_text(path, json.dumps(doc, indent=0))


def _even_grid(times, fps, root_pos, root_rot, joint_rot):
    from core.geom import quat

    n = int(np.floor(times[-1] * fps + 1e-6)) + 1
    t = np.arange(n) / fps
    i0 = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    a = np.clip((t - times[i0]) / (times[i0 + 1] - times[i0]), 0.0, 1.0)
    pos = root_pos[i0] * (1 - a)[:, None] + root_pos[i0 + 1] * a[:, None]
    rot = quat.slerp(root_rot[i0], root_rot[i0 + 1], a)
    jrot = quat.slerp(joint_rot[i0], joint_rot[i0 + 1], a[:, None])
    return pos, rot, jrot


def _normalized(path: Path, q: np.ndarray, what: str) -> np.ndarray:
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-6):
        i = int(np.argmax(n[:, 0] < 1e-6))
        raise DataError(path, f"{what} quaternion has zero length", where=f"frame {i}")
    return q / n
