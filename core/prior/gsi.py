"""Generative state initialization (GSI): start episodes from windows the prior dreams up.

Architecture: ``windows_to_states`` inverts the feature map for a batch of generated
windows (root pose from the root channels, joints from their 6D rotations; velocities by
finite differences over the window, ignoring the generated velocity channels, as the
reference does) and makes each state valid for the simulator: hinge angles and ball-joint
cones clipped to the MJCF's limits, velocities capped at speeds no real clip reaches, and the
body lifted so no geom is below the floor.
``GSIBuffer`` keeps a ring buffer of such states, sampled by the recipe's ε-function (the
same one the reward uses), and refreshes part of it every few iterations. No dataset is
read at any point. A trainer can have the next refresh sampled ahead on a low-priority
thread (``prefetch``): the same states land in the same slots at the same iteration as
when ``refresh`` samples them itself, but the sampling uses the core the PPO update
leaves idle instead of stalling the loop.
"""
from __future__ import annotations

import atexit
import threading

import numpy as np

from core.character.humanoid import CharacterSpec
from core.character.kinematics import forward_kinematics
from core.character.mujoco_pose import pose_to_qpos, velocities_to_qvel
from core.errors import ConfigError
from core.geom import quat
from core.motion.feature_inverse import windows_to_poses
from core.sim.state_init import InitStates

FPS = 30.0

# Velocity bounds for generated states. Finite differences of a jittery sample (an undertrained
# prior, a joint flipping between frames) give speeds no body reaches, and MuJoCo blows up within
# a few steps from such starts: of 64 DDPM states from a 1000-step test prior, 27 went non-finite
# within 10 control steps unbounded, 10 with a 35 rad/s joint cap, none with the caps below.
# Measured through this same conversion, the DeepMimic clips reach root 4.6 m/s, root spin
# 12.1 rad/s and a joint 30.5 rad/s (backflip), so the caps leave real motion (nearly) untouched.
MAX_ROOT_SPEED = 10.0  # m/s, above sprinting
MAX_ROOT_SPIN = 20.0  # rad/s
MAX_JOINT_SPEED = 30.0  # rad/s, the norm of a joint's angular velocity


def _limit_balls(spec: CharacterSpec, model, joint_rot: np.ndarray) -> np.ndarray:
    """Shrink ball-joint rotations that exceed the MJCF cone to the cone's edge."""
    out = joint_rot.copy()
    for j, joint in enumerate(spec.joints):
        if joint.kind != "ball":
            continue
        limit = float(model.jnt_range[model.joint(joint.name).id][1])
        e = quat.to_expmap(out[..., j, :])
        ang = np.linalg.norm(e, axis=-1, keepdims=True)
        scale = np.minimum(1.0, limit / np.maximum(ang, 1e-9))
        out[..., j, :] = quat.from_expmap(e * scale)
    return out


def _lowest_point(model, data, qpos: np.ndarray) -> np.ndarray:
    """Lowest point of any character geom, for each row of ``qpos``."""
    import mujoco

    lows = np.empty(len(qpos))
    body_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
    for i, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        low = np.inf
        for g in body_geoms:
            # The geom's world AABB bottom: centre z minus its vertical half-extent.
            R = data.geom_xmat[g].reshape(3, 3)
            size = model.geom_size[g]
            t = model.geom_type[g]
            if t == mujoco.mjtGeom.mjGEOM_SPHERE:
                half = size[0]
            elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
                half = abs(R[2, 2]) * size[1] + size[0]
            elif t == mujoco.mjtGeom.mjGEOM_BOX:
                half = float(np.abs(R[2]) @ size[:3])
            else:
                half = float(model.geom_rbound[g])
            low = min(low, data.geom_xpos[g][2] - half)
        lows[i] = low
    return lows


def windows_to_states(spec: CharacterSpec, layout, windows: np.ndarray, model, fps: float = FPS) -> InitStates:
    """Valid simulator states (and 10-frame histories) from generated feature windows."""
    import mujoco

    root_pos, root_rot, joint_rot = windows_to_poses(spec, layout, windows)
    joint_rot = _limit_balls(spec, model, joint_rot)
    n, W = root_pos.shape[:2]
    # Velocities: forward differences over the window; the last frame copies the one before.
    v = (root_pos[:, 1:] - root_pos[:, :-1]) * fps
    root_vel = np.concatenate([v, v[:, -1:]], axis=1)
    dq = quat.mul(root_rot[:, 1:], quat.conj(root_rot[:, :-1]))
    w = quat.to_expmap(dq) * fps
    root_ang = np.concatenate([w, w[:, -1:]], axis=1)
    dj = quat.mul(quat.conj(joint_rot[:, :-1]), joint_rot[:, 1:])
    jw = quat.to_expmap(dj) * fps
    joint_ang = np.concatenate([jw, jw[:, -1:]], axis=1)

    root_vel, root_ang = _cap_norm(root_vel, MAX_ROOT_SPEED), _cap_norm(root_ang, MAX_ROOT_SPIN)
    joint_ang = _cap_norm(joint_ang, MAX_JOINT_SPEED)  # a hinge's dof speed is at most its joint's norm

    nq, nv = spec_sizes(spec)
    qpos = pose_to_qpos(spec, root_pos[:, -1], root_rot[:, -1], joint_rot[:, -1], nq)
    qvel = velocities_to_qvel(spec, root_rot[:, -1], root_vel[:, -1], root_ang[:, -1], joint_ang[:, -1], nv)
    # Lift every state (and its whole history) so nothing starts below the floor.
    data = mujoco.MjData(model)
    full = np.tile(np.asarray(model.qpos0), (n, 1))
    full[:, :nq] = qpos
    lift = np.maximum(0.0, -_lowest_point(model, data, full))
    qpos[:, 2] += lift
    root_pos = root_pos + np.stack([np.zeros(n), np.zeros(n), lift], axis=-1)[:, None, :]
    hist_pos, hist_rot = forward_kinematics(spec, root_pos, root_rot, joint_rot)
    return InitStates(qpos=qpos, qvel=qvel, hist_pos=hist_pos, hist_rot=hist_rot,
                      hist_vel=root_vel, hist_ang=root_ang)


def _cap_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale vectors (last axis) longer than ``limit`` down to it, keeping their direction."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v * np.minimum(1.0, limit / np.maximum(n, 1e-12))


def spec_sizes(spec: CharacterSpec) -> tuple[int, int]:
    nq = 7 + sum(4 if j.kind == "ball" else 1 if j.kind == "hinge" else 0 for j in spec.joints)
    nv = 6 + sum(j.num_dofs for j in spec.joints)
    return nq, nv


class GSIBuffer:
    """A ring buffer of generated initial states; an env ``state_init`` callable."""

    def __init__(self, prior, spec: CharacterSpec, model, eps_fn=None, size: int = 4096,
                 refresh_count: int = 1024, sampler: str = "ddpm", steps: int = 10, batch: int = 256,
                 seed: int = 0):
        self.prior, self.spec, self.model = prior, spec, model
        self.eps_fn = eps_fn if eps_fn is not None else prior.eps_fn()
        self.size, self.refresh_count = int(size), int(refresh_count)
        self.sampler, self.steps, self.batch = sampler, int(steps), int(batch)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"the GSI seed must be an integer >= 0, got {seed!r}")
        self.seed = int(seed)
        self._states: InitStates | None = None  # sampled at first use, so a resumed run's restore samples it once
        self._next = 0
        self.generated = 0
        self._ahead: _Ahead | None = None  # the next refresh, being sampled on a helper thread
        self.prefetches = self.served_ahead = 0  # samplings started ahead; refreshes that took one

    _FIELDS = ("qpos", "qvel", "hist_pos", "hist_rot", "hist_vel", "hist_ang")

    @property
    def states(self) -> InitStates:
        """The buffer's states; the first ``size`` are sampled when first asked for."""
        if self._states is None:
            self._fill(self.size)
        return self._states

    @classmethod
    def for_env(cls, prior, env, eps_fn=None, size: int = 4096, seed: int = 0) -> "GSIBuffer":
        """A buffer for ``env``'s character and scene that regenerates a quarter of itself per
        refresh (the reference: 1024 of 4096), the rule training and evaluation share."""
        return cls(prior, env.spec, env.model, eps_fn=eps_fn, size=size, refresh_count=max(1, size // 4), seed=seed)

    def _generate(self, n: int) -> InitStates:
        states = self._sample(self.generated, n)
        self.generated += n
        return states

    def _sample(self, start: int, n: int, cancel: threading.Event | None = None) -> InitStates:
        """States ``start`` .. ``start + n - 1`` of the seed's stream (a pure function of the two).
        With ``cancel``, it stops with ``Cancelled`` at the next denoiser call once the event is set."""
        import torch

        from core.diffusion.sampling import ddim_sample, ddpm_sample

        def checked(x, t, _eps=self.eps_fn):
            if cancel.is_set():
                raise Cancelled
            return _eps(x, t)

        eps_fn = self.eps_fn if cancel is None else checked
        out = []
        for i in range(0, n, self.batch):
            k = min(self.batch, n - i)
            # The seed's stream, keyed by the batch's first index: with seed + index, seeds 0 and 256 shared batches
            key = np.random.SeedSequence(self.seed, spawn_key=(start + i,))
            g = torch.Generator().manual_seed(int(key.generate_state(1, np.uint64)[0]) >> 1)
            shape = (k, self.prior.window, self.prior.channels)
            if self.sampler == "ddpm":
                x = ddpm_sample(eps_fn, self.prior.schedule, shape, generator=g)
            else:
                x = ddim_sample(eps_fn, self.prior.schedule, shape, steps=self.steps, generator=g)
            out.append(self.prior.denormalize(x).numpy())
        return windows_to_states(self.spec, self.prior.layout, np.concatenate(out), self.model)

    def _fill(self, n: int) -> None:
        ahead, self._ahead = self._ahead, None
        if ahead is not None and ahead.start == self.generated and ahead.n == n and ahead.done():
            new = ahead.result()  # sampled ahead: the very states _generate would make
            self.generated += n
            self.served_ahead += 1
        else:
            # Not ready (or for another position): waiting on a lowest-priority thread could take far
            # longer than sampling here, when other busy processes share the cores, so it is told to
            # stop and the states (a pure function of their indices) are sampled at this priority.
            if ahead is not None:
                ahead.stop(wait=False)
            new = self._generate(n)
        if self._states is None:
            self._states = new
            return
        idx = (self._next + np.arange(n)) % self.size
        for name in self._FIELDS:
            getattr(self._states, name)[idx] = getattr(new, name)
        self._next = int((self._next + n) % self.size)

    def refresh(self) -> None:
        """Overwrite the oldest ``refresh_count`` states with new samples (those ``prefetch`` sampled
        ahead, if they are done by now)."""
        if self._states is None:  # the first fill comes first
            self._fill(self.size)
        self._fill(min(self.refresh_count, self.size))

    def prefetch(self) -> None:
        """Start sampling the next refresh's states on a low-priority helper thread; ``refresh`` takes
        them if they are done by then (else it samples them itself). Anything else that moves the
        buffer (``restore``) makes them stale, and they are then dropped unused."""
        if self._states is None or self._ahead is not None:
            return
        self._ahead = _Ahead(self._sample, self.generated, min(self.refresh_count, self.size))
        self.prefetches += 1

    def close(self) -> None:
        """Stop sampling ahead and wait for the helper thread to end (at its next denoiser call, or
        when a conversion to states under way is done)."""
        ahead, self._ahead = self._ahead, None
        if ahead is not None:
            ahead.stop()

    def position(self) -> dict:
        """How far the buffer has come (JSON-able): ``restore`` rebuilds it from this and the seed."""
        return {"generated": int(self.generated), "next": int(self._next)}

    def restore(self, position: dict) -> None:
        """The buffer as it was at ``position``: each state sits in slot (its index mod size), so the
        last ``size`` generated states are the buffer; the fills that made them are sampled again,
        whole, as they were first (a batch's noise depends on its first index only)."""
        size, rc = self.size, min(self.refresh_count, self.size)
        try:
            generated, nxt = int(position["generated"]), int(position["next"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"bad GSI position {position!r} ({exc})") from None
        self.close()  # what was being sampled ahead was for the position being replaced
        if generated == 0 and nxt == 0:  # never used: it stays unsampled until it is
            self._states, self.generated, self._next = None, 0, 0
            return
        refreshes, rest = divmod(generated - size, rc)
        if generated < size or rest or nxt != (refreshes * rc) % size:
            raise ValueError(f"GSI position {position} does not fit a buffer of {size} refreshed by {rc}")
        fills = [(0, size)] + [(size + j * rc, rc) for j in range(refreshes)]
        states = None
        for start, n in fills:
            if start + n <= generated - size:
                continue  # overwritten since
            self.generated = start
            new = self._generate(n)
            if states is None:  # every slot is written below: the last `size` states cover them all
                states = InitStates(**{k: np.empty((size,) + getattr(new, k).shape[1:], getattr(new, k).dtype)
                                       for k in self._FIELDS})
            keep = np.arange(start, start + n) >= generated - size
            slots = np.arange(start, start + n)[keep] % size
            for name in self._FIELDS:
                getattr(states, name)[slots] = getattr(new, name)[keep]
        self._states, self.generated, self._next = states, generated, nxt

    def __call__(self, ids, rng: np.random.Generator) -> InitStates:
        pick = rng.integers(0, len(self.states), size=len(ids))
        return self.states.take(pick)


class Cancelled(Exception):
    """Sampling ahead was stopped (``GSIBuffer.close``, a restore, the interpreter's exit)."""


class _Ahead:
    """One refresh's states, sampled on a helper thread at the lowest CPU priority, so it takes what
    the loop leaves idle. A daemon thread, stopped at exit by ``_stop_all``: a thread still inside
    torch when the interpreter tears down aborts the process ("terminate called without an active
    exception"), so none may outlive the atexit handlers."""

    def __init__(self, sample, start: int, n: int):
        self.start, self.n = start, n
        self._out: InitStates | None = None
        self._error: BaseException | None = None
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(sample,), name="gsi-prefetch", daemon=True)
        with _LIVE_LOCK:
            _LIVE.add(self)
        try:
            self._thread.start()
        except BaseException:
            with _LIVE_LOCK:
                _LIVE.discard(self)
            raise

    def _run(self, sample) -> None:
        from core.thread_priority import lower_current_thread

        lower_current_thread(19)
        try:
            self._out = sample(self.start, self.n, self._cancel)
        except BaseException as exc:  # re-raised where the states are taken
            self._error = exc
        finally:
            with _LIVE_LOCK:
                _LIVE.discard(self)

    def done(self) -> bool:
        return not self._thread.is_alive()

    def result(self) -> InitStates:
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._out is not None
        return self._out

    def stop(self, wait: bool = True) -> None:
        self._cancel.set()
        if wait:
            self._thread.join()


_LIVE: set[_Ahead] = set()  # helper threads still sampling
_LIVE_LOCK = threading.Lock()


@atexit.register
def _stop_all() -> None:
    with _LIVE_LOCK:
        live = list(_LIVE)
    for ahead in live:
        ahead.stop()
