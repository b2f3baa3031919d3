"""The SMP humanoid: names, tree, joints, limits, key bodies and body groups.

Architecture: the MJCF in ``resources/characters/humanoid.xml`` is the one source of the
geometry (segment offsets, shapes, masses); this module reads it once through MuJoCo and
adds what the MJCF cannot say: which bodies are key bodies, the body groups used by masked
priors, per-axis limits of the spherical joints, and the action bounds. Everything else in
core (motion, features, sim, reward) asks a ``CharacterSpec`` instead of hard-coding names.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from core.paths import RESOURCES

CHARACTER_ID = "smp_humanoid_v1"
MJCF_PATH = RESOURCES / "characters" / "humanoid.xml"

BODY_NAMES: tuple[str, ...] = (
    "pelvis", "torso", "head",
    "right_upper_arm", "right_lower_arm", "right_hand",
    "left_upper_arm", "left_lower_arm", "left_hand",
    "right_thigh", "right_shin", "right_foot",
    "left_thigh", "left_shin", "left_foot",
)
KEY_BODIES: tuple[str, ...] = ("head", "right_hand", "left_hand", "right_foot", "left_foot")
FOOT_BODIES: tuple[str, ...] = ("right_foot", "left_foot")

# Body groups for masked composition of priors. A body's joint rotation (and, for key
# bodies, its position) belongs to the group; root channels belong to "root".
BODY_GROUPS: dict[str, tuple[str, ...]] = {
    "upper": ("torso", "head", "right_upper_arm", "right_lower_arm", "right_hand",
              "left_upper_arm", "left_lower_arm", "left_hand"),
    "lower": ("pelvis", "right_thigh", "right_shin", "right_foot", "left_thigh", "left_shin", "left_foot"),
    "spine": ("torso", "head"),
    "right_arm": ("right_upper_arm", "right_lower_arm", "right_hand"),
    "left_arm": ("left_upper_arm", "left_lower_arm", "left_hand"),
    "right_leg": ("right_thigh", "right_shin", "right_foot"),
    "left_leg": ("left_thigh", "left_shin", "left_foot"),
}

# Per-axis limits (radians) of each joint about the body's own x, y, z axes, mapped from
# DeepMimic's Y-up limits with (x, y, z) -> (x, -z, y). Hinges list one pair.
_JOINT_LIMITS: dict[str, tuple[tuple[float, float], ...]] = {
    "chest": ((-1.2, 1.2), (-1.2, 1.2), (-1.2, 1.2)),
    "neck": ((-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0)),
    "right_shoulder": ((-3.14, 0.5), (-3.14, 0.7), (-1.5, 1.5)),
    "right_elbow": ((-3.14, 0.0),),
    "left_shoulder": ((-0.5, 3.14), (-3.14, 0.7), (-1.5, 1.5)),
    "left_elbow": ((-3.14, 0.0),),
    "right_hip": ((-1.2, 1.2), (-2.57, 1.57), (-1.0, 1.0)),
    "right_knee": ((0.0, 3.14),),
    "right_ankle": ((-1.0, 1.0), (-1.57, 1.57), (-1.0, 1.0)),
    "left_hip": ((-1.2, 1.2), (-2.57, 1.57), (-1.0, 1.0)),
    "left_knee": ((0.0, 3.14),),
    "left_ankle": ((-1.0, 1.0), (-1.57, 1.57), (-1.0, 1.0)),
}

# Left/right pairs, for mirroring.
_MIRROR_PAIRS = (("right_upper_arm", "left_upper_arm"), ("right_lower_arm", "left_lower_arm"),
                 ("right_hand", "left_hand"), ("right_thigh", "left_thigh"),
                 ("right_shin", "left_shin"), ("right_foot", "left_foot"))


@dataclass(frozen=True)
class Joint:
    """The joint that attaches ``body`` to its parent."""

    name: str
    body: str
    kind: str  # "ball", "hinge" or "fixed"
    axis: tuple[float, float, float] | None  # hinge axis in the body frame
    limits: tuple[tuple[float, float], ...]
    qpos_slice: slice | None  # into MuJoCo qpos
    dof_slice: slice | None  # into MuJoCo qvel
    action_slice: slice | None  # into the 28-D action / PD-target vector

    @property
    def num_dofs(self) -> int:
        return {"ball": 3, "hinge": 1, "fixed": 0}[self.kind]


@dataclass(frozen=True)
class CharacterSpec:
    """Everything the engine needs to know about one simulated character."""

    character_id: str
    mjcf_path: Path
    body_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray  # (B, 3) body position in its parent's frame (rest pose)
    joints: tuple[Joint, ...]  # one per non-root body, in body order 1..B-1
    key_bodies: tuple[str, ...]
    body_groups: dict[str, tuple[str, ...]]
    foot_box_half: np.ndarray  # (3,) half extents of a foot box
    foot_box_pos: np.ndarray  # (3,) its centre in the foot frame
    body_masses: np.ndarray
    action_low: np.ndarray = field(repr=False)
    action_high: np.ndarray = field(repr=False)
    mirror_index: np.ndarray = field(repr=False)  # body i <-> body mirror_index[i]

    @property
    def num_bodies(self) -> int:
        return len(self.body_names)

    @property
    def num_joints(self) -> int:
        """Non-root joints (including fixed ones), i.e. bodies 1..B-1."""
        return len(self.joints)

    @property
    def num_actions(self) -> int:
        return int(self.action_low.shape[0])

    @property
    def rest_action(self) -> np.ndarray:
        """The normalized action (in [-1, 1]) whose PD targets are the rest pose (every joint at
        angle 0, the MJCF's reference configuration). Not 0: the action maps to mid-range targets,
        and a hinge's mid-range is half bent (knees at 80 degrees)."""
        mid = 0.5 * (self.action_low + self.action_high)
        half = 0.5 * (self.action_high - self.action_low)
        return -mid / half

    def body_index(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError:
            raise ValueError(f"unknown body {name!r}; bodies are: {', '.join(self.body_names)}") from None

    @property
    def key_body_indices(self) -> np.ndarray:
        return np.array([self.body_index(n) for n in self.key_bodies])

    @property
    def foot_indices(self) -> np.ndarray:
        return np.array([self.body_index(n) for n in FOOT_BODIES])

    def group_bodies(self, group: str) -> tuple[str, ...]:
        if group in self.body_groups:
            return self.body_groups[group]
        if group in self.body_names:
            return (group,)
        raise ValueError(
            f"unknown body group {group!r}; groups are: {', '.join(self.body_groups)} "
            f"(or a single body name)"
        )


def _action_bounds(joints: tuple[Joint, ...]) -> tuple[np.ndarray, np.ndarray]:
    """PD-target bounds: 1.2x the largest limit for a ball joint, 1.4x the half range for a hinge."""
    lo: list[float] = []
    hi: list[float] = []
    for j in joints:
        if j.kind == "ball":
            m = 1.2 * max(max(abs(a), abs(b)) for a, b in j.limits)
            lo += [-m] * 3
            hi += [m] * 3
        elif j.kind == "hinge":
            a, b = j.limits[0]
            mid, half = 0.5 * (a + b), 0.5 * (b - a)
            lo.append(mid - 1.4 * half)
            hi.append(mid + 1.4 * half)
    return np.array(lo), np.array(hi)


@lru_cache(maxsize=4)
def load_character(mjcf_path: str | Path = MJCF_PATH) -> CharacterSpec:
    """Read the humanoid MJCF and build its spec (cached)."""
    import mujoco

    from core.errors import DataError

    path = Path(mjcf_path)
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with its own parser text
        raise DataError(path, f"MuJoCo could not load the character: {exc}") from None
    names = tuple(model.body(i).name for i in range(1, model.nbody))
    missing = [n for n in BODY_NAMES if n not in names]
    if missing:
        raise DataError(path, f"the character lacks required bodies {missing}; expected bodies {list(BODY_NAMES)}")
    if names != BODY_NAMES:
        raise DataError(path, f"bodies must appear in the order {list(BODY_NAMES)}, found {list(names)}")

    parents = tuple(int(model.body_parentid[i]) - 1 for i in range(1, model.nbody))
    offsets = np.array(model.body_pos[1:], dtype=float)

    actuator_of_joint: dict[int, list[int]] = {}
    for a in range(model.nu):
        actuator_of_joint.setdefault(int(model.actuator_trnid[a, 0]), []).append(a)

    joints: list[Joint] = []
    for b in range(1, len(names)):
        body_id = b + 1
        jnt_ids = [j for j in range(model.njnt) if model.jnt_bodyid[j] == body_id]
        if not jnt_ids:
            joints.append(Joint(names[b] + "_fixed", names[b], "fixed", None, (), None, None, None))
            continue
        j = jnt_ids[0]
        jname = model.joint(j).name
        jtype = int(model.jnt_type[j])
        kind = {int(mujoco.mjtJoint.mjJNT_BALL): "ball", int(mujoco.mjtJoint.mjJNT_HINGE): "hinge"}.get(jtype)
        if kind is None:
            raise DataError(path, f"joint {jname!r} must be a ball or hinge joint")
        qadr, dadr = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
        nq, nd = (4, 3) if kind == "ball" else (1, 1)
        acts = actuator_of_joint.get(j, [])
        if len(acts) != nd or acts != list(range(acts[0], acts[0] + nd)):
            raise DataError(path, f"joint {jname!r} needs {nd} consecutive actuators, found {len(acts)}")
        limits = _JOINT_LIMITS.get(jname)
        if limits is None:
            raise DataError(path, f"no limits known for joint {jname!r}")
        axis = tuple(float(x) for x in model.jnt_axis[j]) if kind == "hinge" else None
        joints.append(Joint(jname, names[b], kind, axis, limits, slice(qadr, qadr + nq),
                            slice(dadr, dadr + nd), slice(acts[0], acts[0] + nd)))

    foot_geom = model.geom("right_foot")
    lo, hi = _action_bounds(tuple(joints))
    idx = {n: i for i, n in enumerate(names)}
    mirror = np.arange(len(names))
    for a, b in _MIRROR_PAIRS:
        mirror[idx[a]], mirror[idx[b]] = idx[b], idx[a]
    return CharacterSpec(
        character_id=CHARACTER_ID,
        mjcf_path=path,
        body_names=names,
        parents=parents,
        offsets=offsets,
        joints=tuple(joints),
        key_bodies=KEY_BODIES,
        body_groups=dict(BODY_GROUPS),
        foot_box_half=np.array(foot_geom.size, dtype=float),
        foot_box_pos=np.array(foot_geom.pos, dtype=float),
        body_masses=np.array(model.body_mass[1:], dtype=float),
        action_low=lo,
        action_high=hi,
        mirror_index=mirror,
    )


def humanoid() -> CharacterSpec:
    """The project's default character."""
    return load_character(MJCF_PATH)
