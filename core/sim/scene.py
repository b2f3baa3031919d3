"""The simulated scene: the character's MJCF plus task bodies and contact sensors.

Architecture: the character MJCF stays the one source of the humanoid; a task only names
extra free bodies (a ball, a box) as ``SceneObject``s. ``build_scene`` loads the MJCF with
``mujoco.MjSpec``, appends those bodies after the character (so the character's bodies,
qpos and qvel come first, as ``core.character.mujoco_pose`` assumes), and adds one contact
sensor per character body against the floor plus one per object against the character's
subtree. Contacts therefore come back from ``mujoco.rollout`` as plain ``sensordata``
without touching ``MjData.contact`` from Python.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.character.humanoid import MJCF_PATH, CharacterSpec, load_character
from core.errors import ConfigError, DataError
from core.sim.fast_kinematics import PoseKinematics

FLOOR_GEOM = "floor"


@dataclass(frozen=True)
class SceneObject:
    """A free rigid body a task adds to the scene (ball, box)."""

    name: str
    shape: str  # "sphere" or "box"
    size: tuple[float, ...]  # sphere: (radius,), box: half extents (x, y, z)
    mass: float
    rgba: tuple[float, float, float, float] = (0.9, 0.5, 0.2, 1.0)
    park: tuple[float, float, float] = (50.0, 50.0, 0.5)  # where it waits when unused
    friction: float = 1.0


@dataclass
class Scene:
    """A compiled scene and the addresses the env needs."""

    model: object  # mujoco.MjModel
    spec: CharacterSpec
    objects: tuple[SceneObject, ...]
    char_nq: int
    char_nv: int
    object_qpos: dict[str, slice] = field(default_factory=dict)  # 7 numbers each
    object_qvel: dict[str, slice] = field(default_factory=dict)  # 6 numbers each
    floor_sensor: slice = field(default_factory=lambda: slice(0, 0))  # sensordata: one per character body, floor contacts
    object_sensor: dict[str, int] = field(default_factory=dict)  # sensordata: object vs character
    kinematics: PoseKinematics = field(init=False, repr=False)  # the character's batched qpos -> body states

    def __post_init__(self):
        self.kinematics = PoseKinematics(self.spec)

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    @property
    def state_size(self) -> int:
        """Size of MuJoCo's FULLPHYSICS state: [time, qpos, qvel] (no actuator activations)."""
        return 1 + self.nq + self.nv + int(self.model.na)

    def qpos_index(self) -> slice:
        return slice(1, 1 + self.nq)

    def qvel_index(self) -> slice:
        return slice(1 + self.nq, 1 + self.nq + self.nv)


def build_scene(objects: tuple[SceneObject, ...] = (), mjcf_path: str | Path = MJCF_PATH,
                timestep: float = 1.0 / 120.0) -> Scene:
    """Compile the character MJCF with ``objects`` added; raises DataError/ConfigError."""
    import mujoco

    path = Path(mjcf_path)
    spec = load_character(path)  # checks the required bodies and joints
    try:
        ms = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:
        raise DataError(path, f"MuJoCo could not load the scene: {exc}") from None
    if ms.geom(FLOOR_GEOM) is None:
        raise DataError(path, f"the scene needs a ground plane geom named {FLOOR_GEOM!r}")
    if not (timestep > 0 and np.isfinite(timestep)):
        raise ConfigError(f"timestep must be a positive number of seconds, got {timestep!r}")
    ms.option.timestep = float(timestep)
    char = mujoco.MjModel.from_xml_path(str(path))
    names = [o.name for o in objects]
    if len(set(names)) != len(names):
        raise ConfigError(f"scene objects need distinct names, got {names}")
    for o in objects:
        if o.name in spec.body_names:
            raise ConfigError(f"scene object {o.name!r} clashes with a character body")
        body = ms.worldbody.add_body(name=o.name, pos=list(o.park))
        body.add_freejoint(name=o.name + "_root")
        if o.shape == "sphere":
            gtype, size = mujoco.mjtGeom.mjGEOM_SPHERE, [o.size[0], 0.0, 0.0]
        elif o.shape == "box":
            gtype, size = mujoco.mjtGeom.mjGEOM_BOX, list(o.size[:3])
        else:
            raise ConfigError(f"scene object shape must be 'sphere' or 'box', got {o.shape!r}")
        body.add_geom(name=o.name, type=gtype, size=size, mass=o.mass, rgba=list(o.rgba),
                      contype=1, conaffinity=1, condim=3, friction=[o.friction, 0.005, 0.0001])
    found = [1, 0, 1]  # data = "found" (count of contacts), reduce none, num 1
    for b in spec.body_names:
        ms.add_sensor(name=f"floor_{b}", type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=mujoco.mjtObj.mjOBJ_BODY,
                      objname=b, reftype=mujoco.mjtObj.mjOBJ_GEOM, refname=FLOOR_GEOM, intprm=found)
    for o in objects:  # XBODY = the character's whole subtree
        ms.add_sensor(name=f"hit_{o.name}", type=mujoco.mjtSensor.mjSENS_CONTACT, objtype=mujoco.mjtObj.mjOBJ_XBODY,
                      objname=spec.body_names[0], reftype=mujoco.mjtObj.mjOBJ_GEOM, refname=o.name, intprm=found)
    try:
        model = ms.compile()
    except Exception as exc:
        raise DataError(path, f"the scene did not compile: {exc}") from None
    B = spec.num_bodies
    scene = Scene(model=model, spec=spec, objects=tuple(objects), char_nq=int(char.nq), char_nv=int(char.nv),
                  floor_sensor=slice(0, B))
    for k, o in enumerate(objects):
        j = model.joint(o.name + "_root").id
        qa, da = int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])
        scene.object_qpos[o.name] = slice(qa, qa + 7)
        scene.object_qvel[o.name] = slice(da, da + 6)
        scene.object_sensor[o.name] = B + k
    return scene
