"""Implausible variants of real feature windows, for checking that a prior tells them apart.

Each function returns raw (unnormalized) feature windows ``(N, W, C)`` built with the same
feature function (and feature ``frame``) as the training data, so a prior's SDS loss on them can be compared with
its loss on real held-out windows (tests, the prior inspector).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from core.character.humanoid import CharacterSpec
from core.motion.features import (FEATURE_FPS, WINDOW, FeatureLayout, feature_layout, motion_frame_states,
                                  window_features)

ROOT_BLOCKS = ("root_pos", "root_rot", "root_vel", "root_ang")


def _windows_from_index(states, idx: np.ndarray, spec: CharacterSpec, frame: str = "heading") -> np.ndarray:
    if len(idx) == 0:  # a clip shorter than one window (a prior sample played twice as fast): no windows
        return np.zeros((0, idx.shape[1], feature_layout(spec).per_frame))
    bp, br, rv, ra = states
    return window_features(spec, bp[idx], br[idx], rv[idx], ra[idx], frame)


def _ends(T: int, span: int, stride: int) -> np.ndarray:
    return np.arange(span - 1, T, stride)


def real_windows(motion, spec: CharacterSpec, stride: int = 1, window: int = WINDOW,
                 frame: str = "heading") -> np.ndarray:
    states = motion_frame_states(motion, spec, FEATURE_FPS)
    ends = _ends(len(states[0]), window, stride)
    return _windows_from_index(states, ends[:, None] + np.arange(-window + 1, 1)[None], spec, frame)


def time_warped(motion, spec: CharacterSpec, speed: float = 2.0, stride: int = 1, window: int = WINDOW,
                frame: str = "heading") -> np.ndarray:
    """Poses played ``speed`` times too fast (or slow), with the clip's real velocities."""
    states = motion_frame_states(motion, spec, FEATURE_FPS / speed)
    ends = _ends(len(states[0]), window, stride)
    return _windows_from_index(states, ends[:, None] + np.arange(-window + 1, 1)[None], spec, frame)


def frozen(motion, spec: CharacterSpec, frozen_frames: int = 5, stride: int = 1, window: int = WINDOW,
           still: bool = False, frame: str = "heading") -> np.ndarray:
    """The last ``frozen_frames`` frames of each window repeat the frame before them.

    By default the repeated frames keep that frame's root velocities (a playback hitch: the pose
    holds while the velocity channels still say it moves, which no simulator produces). With
    ``still`` their root linear and angular velocities are zero, as in a simulated character
    that stops dead mid-stride."""
    states = motion_frame_states(motion, spec, FEATURE_FPS)
    ends = _ends(len(states[0]), window, stride)
    idx = ends[:, None] + np.arange(-window + 1, 1)[None]
    idx[:, window - frozen_frames:] = idx[:, window - frozen_frames - 1:window - frozen_frames]
    out = _windows_from_index(states, idx, spec, frame)
    if still:
        layout = feature_layout(spec)
        for name in ("root_vel", "root_ang"):
            out[:, window - frozen_frames:, layout.slice(name)] = 0.0
    return out


def held_pose(motion, spec: CharacterSpec, stride: int = 1, window: int = WINDOW,
              frame: str = "heading") -> np.ndarray:
    """Each window's last frame held for the whole window, root velocities zero.

    A character standing still in a pose of the clip: mid-stride for a walk, which no walker
    holds. A prior that scores these below its real windows pays a policy to stop and stand
    (the pull that the SMP reward's task runs have to overcome)."""
    states = motion_frame_states(motion, spec, FEATURE_FPS)
    ends = _ends(len(states[0]), window, stride)
    out = _windows_from_index(states, np.repeat(ends[:, None], window, axis=1), spec, frame)
    layout = feature_layout(spec)
    for name in ("root_vel", "root_ang"):
        out[..., layout.slice(name)] = 0.0
    return out


def wrong_mirror(motion, spec: CharacterSpec, stride: int = 1, window: int = WINDOW,
                 frame: str = "heading") -> np.ndarray:
    """Left and right limbs swap rotations without reflecting them (a botched mirror)."""
    order = spec.mirror_index[1:] - 1
    m = replace(motion, joint_rot=motion.joint_rot[:, order])
    return real_windows(m, spec, stride, window, frame)


def noisy(windows: np.ndarray, std: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise of ``sigma`` normalizer standard deviations on every channel."""
    return windows + rng.normal(size=windows.shape) * sigma * std


def swapped_root(windows: np.ndarray, donor: np.ndarray, layout: FeatureLayout,
                 rng: np.random.Generator) -> np.ndarray:
    """Each window's root channels replaced by those of a random donor window (another clip)."""
    out = windows.copy()
    pick = donor[rng.integers(0, len(donor), len(windows))]
    for name in ROOT_BLOCKS:
        s = layout.slice(name)
        out[..., s] = pick[..., s]
    return out
