"""Retarget BVH motion of any skeleton onto the humanoid.

Architecture: a retarget map (``resources/retarget/<name>.toml``) names, for each landmark
the humanoid needs (hips, knees, ankles, toes, spine, chest, neck, head, shoulders, elbows,
wrists), the BVH joint that sits there. The source's rest pose is never trusted (many
skeletons, Bandai Namco's among them, have a meaningless zero pose); instead every frame's
*world joint positions* are matched: each humanoid segment is turned so that it points
where the source segment points, with its twist fixed by the plane of the limb's bend (or
by the torso's facing when the limb is straight). Knees and elbows come out as pure hinge
angles. The root follows the source's hip centre, scaled by the ratio of leg lengths, and
the clip is then set on the floor.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.character.humanoid import CharacterSpec, humanoid
from core.errors import DataError
from core.files import read_toml
from core.geom import quat
from core.motion.motion import Motion
from core.paths import RESOURCES

MAP_DIR = RESOURCES / "retarget"

LANDMARKS = (
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_toe", "right_toe", "spine", "neck", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
_UP_AXES = {"y": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),  # (x, y, z) -> (x, -z, y)
            "z": np.eye(3)}


@dataclass(frozen=True)
class RetargetMap:
    name: str
    source: str
    up_axis: str
    joints: dict[str, str]  # landmark -> BVH joint name
    detect: tuple[str, ...]  # joint names whose presence identifies the skeleton

    @classmethod
    def load(cls, path: str | Path) -> "RetargetMap":
        path = Path(path)
        doc = read_toml(path, "retarget map")
        joints = doc.get("joints")
        if not isinstance(joints, dict):
            raise DataError(path, "missing [joints] table mapping landmarks to BVH joint names")
        missing = [k for k in LANDMARKS if k not in joints]
        unknown = [k for k in joints if k not in LANDMARKS]
        if missing or unknown:
            raise DataError(path, f"[joints] must name exactly the landmarks {list(LANDMARKS)}; "
                                  f"missing {missing}, unknown {unknown}")
        bad = [k for k, v in joints.items() if not isinstance(v, str)]
        if bad:
            raise DataError(path, f"[joints] values must be BVH joint names (strings); not for {bad}")
        detect = doc.get("detect", list(joints.values())[:4])
        if not isinstance(detect, list) or not all(isinstance(d, str) for d in detect):
            raise DataError(path, "'detect' must be a list of BVH joint names", where="field 'detect'")
        up = str(doc.get("up_axis", "y")).lower()
        if up not in _UP_AXES:
            raise DataError(path, f"'up_axis' must be one of {sorted(_UP_AXES)}, got {up!r}", where="field 'up_axis'")
        return cls(name=str(doc.get("name", path.stem)), source=str(path), up_axis=up,
                   joints={k: str(v) for k, v in joints.items()},
                   detect=tuple(detect))


def available_maps() -> dict[str, Path]:
    return {p.stem: p for p in sorted(MAP_DIR.glob("*.toml"))}


def find_map(name_or_path: str | Path | None, joint_names: tuple[str, ...], bvh_path: Path) -> RetargetMap:
    """The named map, a map file, or the first bundled map whose joints the skeleton has."""
    if name_or_path is not None:
        p = Path(name_or_path)
        if p.suffix != ".toml":
            maps = available_maps()
            if str(name_or_path) not in maps:
                raise DataError(bvh_path, f"unknown retarget map {name_or_path!r}; bundled maps: {sorted(maps)}")
            p = maps[str(name_or_path)]
        return RetargetMap.load(p)
    names = set(joint_names)
    for p in available_maps().values():
        m = RetargetMap.load(p)
        if set(m.joints.values()) <= names:
            return m
    raise DataError(bvh_path, f"no bundled retarget map fits this skeleton (joints: {', '.join(joint_names[:12])}"
                              f"{'...' if len(joint_names) > 12 else ''}); pass --map with a map file")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _orthonormal_frame(x_hint: np.ndarray, z_axis: np.ndarray) -> np.ndarray:
    """Rotation whose z is ``z_axis`` and whose x is ``x_hint`` made perpendicular to it."""
    z = _unit(z_axis)
    x = _unit(x_hint - np.sum(x_hint * z, axis=-1, keepdims=True) * z)
    y = np.cross(z, x)
    return quat.from_matrix(np.stack([x, y, z], axis=-1))


def _frame_from_left_up(left: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Rotation with y along ``left`` and z as close to ``up`` as orthogonality allows."""
    y = _unit(left)
    z = _unit(up - np.sum(up * y, axis=-1, keepdims=True) * y)
    x = np.cross(y, z)
    return quat.from_matrix(np.stack([x, y, z], axis=-1))


def _limb(parent_dir_x: np.ndarray, root: np.ndarray, mid: np.ndarray, end: np.ndarray, bend_sign: float):
    """Upper-segment rotation and hinge angle of a two-segment limb.

    The humanoid's segments hang along -z at rest and bend about their y axis; the lower
    segment swings toward ``bend_sign * x`` of the upper frame (+1: elbows, -1: knees).
    ``parent_dir_x`` breaks the tie when the limb is straight.
    """
    a = _unit(mid - root)
    b = _unit(end - mid)
    cos_t = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
    theta = np.arccos(cos_t)
    perp = b - cos_t[..., None] * a  # where the lower segment leans, off the upper's line
    bend_dir = bend_sign * perp
    # Blend to the parent's facing as the limb straightens and the bend plane is undefined.
    w = np.clip(np.sin(theta) / np.sin(np.radians(25.0)), 0.0, 1.0)[..., None]
    hint = w * _unit(bend_dir) + (1.0 - w) * parent_dir_x
    upper = _orthonormal_frame(hint, -a)
    # Hinge angle about y: elbows flex negative, knees positive (see the MJCF ranges).
    return upper, -bend_sign * theta


def retarget_positions(pos: dict[str, np.ndarray], fps: float, spec: CharacterSpec, name: str,
                       source: str) -> Motion:
    """Build a Motion from world landmark positions (metres, Z-up), ``pos[landmark]: (T, 3)``."""
    T = len(pos["left_hip"])
    hip_c = 0.5 * (pos["left_hip"] + pos["right_hip"])
    pelvis = _frame_from_left_up(pos["left_hip"] - pos["right_hip"], pos["spine"] - hip_c)
    torso = _frame_from_left_up(pos["left_shoulder"] - pos["right_shoulder"], pos["neck"] - pos["spine"])
    torso_x = quat.rotate(torso, np.broadcast_to([1.0, 0, 0], (T, 3)))
    pelvis_x = quat.rotate(pelvis, np.broadcast_to([1.0, 0, 0], (T, 3)))
    head = _orthonormal_frame(torso_x, pos["head"] - pos["neck"])

    world = {"pelvis": pelvis, "torso": torso, "head": head}
    hinge = {}
    for side in ("left", "right"):
        ua, elbow = _limb(torso_x, pos[f"{side}_shoulder"], pos[f"{side}_elbow"], pos[f"{side}_wrist"], +1.0)
        world[f"{side}_upper_arm"] = ua
        hinge[f"{side}_lower_arm"] = elbow
        th, knee = _limb(pelvis_x, pos[f"{side}_hip"], pos[f"{side}_knee"], pos[f"{side}_ankle"], -1.0)
        world[f"{side}_thigh"] = th
        hinge[f"{side}_shin"] = knee

    y_axis = np.array([0.0, 1.0, 0.0])
    for side in ("left", "right"):
        world[f"{side}_lower_arm"] = quat.mul(world[f"{side}_upper_arm"], quat.from_axis_angle(y_axis, hinge[f"{side}_lower_arm"]))
        world[f"{side}_hand"] = world[f"{side}_lower_arm"]
        shin = quat.mul(world[f"{side}_thigh"], quat.from_axis_angle(y_axis, hinge[f"{side}_shin"]))
        world[f"{side}_shin"] = shin
        # Foot: x toward the toe, flattened by the pitch the toe has when the foot is planted.
        toe_dir = _unit(pos[f"{side}_toe"] - pos[f"{side}_ankle"])
        shin_y = quat.rotate(shin, np.broadcast_to(y_axis, (T, 3)))
        flat_pitch = _planted_pitch(pos[f"{side}_toe"], toe_dir, fps)
        fwd = quat.rotate(quat.from_axis_angle(shin_y, np.full(T, -flat_pitch)), toe_dir)
        z = _unit(np.cross(fwd, shin_y))
        y = np.cross(z, _unit(fwd))
        world[f"{side}_foot"] = quat.from_matrix(np.stack([_unit(fwd), y, z], axis=-1))

    body_rot = np.stack([world[b] for b in spec.body_names], axis=1)
    parents = np.array(spec.parents[1:])
    joint_rot = quat.mul(quat.conj(body_rot[:, parents]), body_rot[:, 1:])
    # Knees and elbows are hinges: keep only their twist about the axis (already pure here,
    # up to round-off), so the clip is exactly representable in the simulator.
    for j, joint in enumerate(spec.joints):
        if joint.kind == "hinge":
            ang = quat.twist_angle(joint_rot[:, j], joint.axis)
            joint_rot[:, j] = quat.from_axis_angle(np.asarray(joint.axis), ang)
        elif joint.kind == "fixed":
            joint_rot[:, j] = quat.identity((T,))
    m = Motion(fps=fps, root_pos=hip_c.copy(), root_rot=pelvis, joint_rot=quat.normalize(joint_rot),
               loop="clamp", name=name, character_id=spec.character_id,
               meta={"source": source, "format": "bvh"})
    return m


def _planted_pitch(toe: np.ndarray, toe_dir: np.ndarray, fps: float) -> float:
    """Pitch of the ankle-to-toe line in frames where the toe rests on its lowest level."""
    h = toe[:, 2]
    speed = np.concatenate([np.linalg.norm(np.diff(toe[:, :2], axis=0), axis=-1) * fps, [np.inf]])
    planted = (h < np.percentile(h, 20) + 0.02) & (speed < 0.3)
    if planted.sum() < 3:
        planted = h <= np.percentile(h, 20)
    pitch = np.arcsin(np.clip(-toe_dir[planted, 2], -1.0, 1.0))
    return float(np.median(pitch))


def retarget_clip(clip, rmap: RetargetMap, spec: CharacterSpec | None = None) -> Motion:
    """Retarget a parsed BVH clip (``core.motion.bvh.BvhClip``) with a map."""
    spec = spec or humanoid()
    names = clip.skeleton.names
    missing = [f"{lm} -> {j!r}" for lm, j in rmap.joints.items() if j not in names]
    if missing:
        raise DataError(clip.source, f"joints missing for retarget map {rmap.name!r} ({rmap.source}): "
                                     f"{', '.join(missing)}; the skeleton has {', '.join(names)}")
    gpos, _ = clip.global_transforms()
    conv = _UP_AXES[rmap.up_axis]
    world = gpos @ conv.T
    pos = {lm: world[:, names.index(j)] for lm, j in rmap.joints.items()}
    # Scale by leg length so the humanoid's feet reach the floor where the source's did.
    src_leg = np.median(
        np.linalg.norm(pos["left_knee"] - pos["left_hip"], axis=-1)
        + np.linalg.norm(pos["left_ankle"] - pos["left_knee"], axis=-1)
        + np.linalg.norm(pos["right_knee"] - pos["right_hip"], axis=-1)
        + np.linalg.norm(pos["right_ankle"] - pos["right_knee"], axis=-1)) / 2.0
    thigh = np.linalg.norm(spec.offsets[spec.body_index("left_shin")])
    shin = np.linalg.norm(spec.offsets[spec.body_index("left_foot")])
    if not np.isfinite(src_leg) or src_leg <= 1e-6:
        raise DataError(clip.source, "the source skeleton's legs have zero length; cannot scale it")
    scale = (thigh + shin) / src_leg
    pos = {k: v * scale for k, v in pos.items()}
    m = retarget_positions(pos, clip.fps, spec, Path(clip.source).stem, clip.source)
    bad = ~np.isfinite(m.joint_rot.reshape(m.num_frames, -1)).all(axis=1)
    if bad.any():
        raise DataError(clip.source, "retargeting produced non-finite rotations (degenerate pose)",
                        where=f"frame {int(np.argmax(bad))}")
    m = m.aligned_to_ground(spec).without_floor_penetration(spec).translated_to_origin()
    m.meta.update({"retarget_map": rmap.name, "scale": float(scale)})
    return m.validated(clip.source)


def retarget_file(path: str | Path, spec: CharacterSpec | None = None,
                  map_name: str | Path | None = None) -> Motion:
    from core.motion.bvh import load_bvh

    path = Path(path)
    clip = load_bvh(path)
    rmap = find_map(map_name, clip.skeleton.names, path)
    return retarget_clip(clip, rmap, spec)
