"""N simulated humanoids on CPU MuJoCo, stepped together at 30 Hz, with a task and a prior history.

Architecture: the env owns one ``(N, state_size)`` array of MuJoCo FULLPHYSICS states and a
``BatchStepper`` (``mujoco.rollout`` on a persistent C++ thread pool, see ``core.sim.stepper``
for why). After each control step it builds a ``SimFrame`` (exact body states by forward
kinematics), lets the task update/observe/reward, checks falls, pushes the frame into a
per-env 10-frame history of body states (what ``core.motion.features.window_features``
needs for the SMP prior), and auto-resets finished envs. Envs whose physics went
non-finite (or that MuJoCo reset itself after an instability) are reset, counted in
``info["nonfinite_resets"]`` and reported as truncated; they never poison the batch.

Step order (MimicKit): action -> physics -> task update -> history -> obs -> reward -> done.

Everything after the physics runs on one thread while the physics runs on all of them, so its
cost counts (the goal is >= 0.8 of raw batched stepping, ``bench/bench_env.py``): the frame
caches the per-frame quantities that observation, task and history share, the history keeps
frame-invariant features, and resets recompute only the reset envs' rows.
``tests/test_vec_env_replay.py`` holds the outputs to a recording of the unoptimised code.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from core.character.humanoid import MJCF_PATH
from core.errors import ConfigError
from core.motion.features import FEATURE_FPS, WINDOW
from core.sim.frames import SimFrame, frame_from_states, replace_rows, with_objects
from core.sim.history import FeatureHistory
from core.sim.observations import char_obs, char_obs_size
from core.sim.scene import build_scene
from core.sim.state_init import InitStates, default_states
from core.sim.stepper import BatchStepper
from core.tasks import Task, make_task
from core.tasks.base import ObjectReset

StateInit = Callable[[np.ndarray, np.random.Generator], InitStates]


class VecEnv:
    """Batched humanoid env. Actions are normalized PD targets in [-1, 1]^28."""

    def __init__(self, num_envs: int = 64, task: str | Task = "imitation", task_config: dict | None = None, *,
                 seed: int = 0, substeps: int = 4, timestep: float = 1.0 / 120.0, num_threads: int = 2,
                 episode_seconds: float | None = None, mjcf_path: str | Path = MJCF_PATH,
                 allowed_contact_bodies: tuple[str, ...] | None = None, min_head_height: float | None | str = "task",
                 state_init: StateInit | None = None, compute_windows: bool = True, global_obs: bool = False):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ConfigError(f"num_envs must be a positive integer, got {num_envs!r}")
        if not isinstance(global_obs, (bool, np.bool_)):
            raise ConfigError(f"global_obs must be true or false, got {global_obs!r}")
        # global_obs (the reference's single-clip setting): policy observations and prior windows in world
        # axes instead of the heading frame; the prior must have been trained on world-frame windows.
        self.global_obs = bool(global_obs)
        if not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ConfigError(f"substeps must be a positive integer, got {substeps!r}")
        if abs(substeps * timestep - 1.0 / FEATURE_FPS) > 1e-6:
            raise ConfigError(f"substeps x timestep must be one 30 Hz control step (1/30 s), got "
                              f"{substeps} x {timestep:g} = {substeps * timestep:g} s; e.g. 4 x 1/120 or 10 x 1/300")
        self.task: Task = task if isinstance(task, Task) else make_task(task, **(task_config or {}))
        if self.global_obs and self.task.goal_dim:
            raise ConfigError(f"global_obs is for tasks without a goal observation (imitation, getup): task "
                              f"{self.task.name!r} observes its goal in the heading frame")
        if isinstance(task, Task) and task_config:
            raise ConfigError("pass task_config only with a task name, not with a Task instance")
        self.num_envs = int(num_envs)
        self.substeps = int(substeps)
        self.dt = 1.0 / FEATURE_FPS
        self.scene = build_scene(self.task.objects, mjcf_path, timestep)
        self.spec = self.scene.spec
        self.model = self.scene.model
        allowed = self.task.allowed_contact_bodies if allowed_contact_bodies is None else tuple(allowed_contact_bodies)
        for b in allowed:
            self.spec.body_index(b) if b in self.spec.body_names else self._bad_body(b)
        self.allowed_contact = np.isin(np.array(self.spec.body_names), np.array(allowed, dtype=object))
        self.min_head_height = self.task.min_head_height if min_head_height == "task" else min_head_height
        seconds = self.task.episode_seconds if episode_seconds is None else float(episode_seconds)
        if not seconds > 0:
            raise ConfigError(f"episode_seconds must be positive, got {episode_seconds!r}")
        self.max_steps = int(round(seconds * FEATURE_FPS))
        self.state_init = state_init
        self.compute_windows = bool(compute_windows)
        self._head = self.spec.body_index("head")
        self._mid = 0.5 * (self.spec.action_low + self.spec.action_high)
        self._half = 0.5 * (self.spec.action_high - self.spec.action_low)
        self.stepper = BatchStepper(self.model, num_threads)
        self.task.bind(self.num_envs)
        self.char_obs_size = char_obs_size(self.spec)
        self.obs_size = self.char_obs_size + self.task.goal_dim
        self.num_actions = self.spec.num_actions
        self.nonfinite_resets = 0
        self._rng = np.random.default_rng(seed)
        N = self.num_envs
        self._row0 = np.zeros(self.scene.state_size)
        self._row0[self.scene.qpos_index()] = self.model.qpos0
        self._states = np.tile(self._row0, (N, 1))
        self._steps = np.zeros(N, dtype=np.int64)
        self.history = FeatureHistory(self.spec, N, WINDOW, frame="world" if self.global_obs else "heading")
        self.feature_layout = self.history.layout
        self._rest_frame = frame_from_states(self.scene, self._row0[None])
        self._frame: SimFrame = frame_from_states(self.scene, self._states)

    def _bad_body(self, b: str):
        raise ConfigError(f"allowed contact body {b!r} is not a body; bodies: {', '.join(self.spec.body_names)}")

    # --- resets ------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict]:
        """Reset every env; returns (obs (N, obs_size), info)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._reset_envs(np.arange(self.num_envs))
        return self._obs(self._frame), {}

    def reset_to(self, env_ids, states: InitStates) -> np.ndarray:
        """Start envs ``env_ids`` from given character states (RSI, GSI, ...); returns all obs."""
        ids = np.asarray(env_ids, dtype=int).reshape(-1)
        if len(states) != len(ids):
            raise ConfigError(f"reset_to got {len(states)} states for {len(ids)} envs")
        if states.qpos.shape[1] != self.scene.char_nq or states.qvel.shape[1] != self.scene.char_nv:
            raise ConfigError(f"reset_to expects qpos (n, {self.scene.char_nq}) and qvel (n, {self.scene.char_nv}), "
                              f"got {states.qpos.shape} and {states.qvel.shape}")
        self._apply_init(ids, states)
        self._start_task(ids)
        return self._obs(self._frame)

    def _init_states(self, ids: np.ndarray) -> InitStates:
        init = self.task.initial_states(ids, self._rng)
        if init is None and self.state_init is not None:
            init = self.state_init(ids, self._rng)
        if init is None:
            init = default_states(self.model, len(ids))
            init.qpos, init.qvel = init.qpos[:, :self.scene.char_nq], init.qvel[:, :self.scene.char_nv]
        return init

    def _reset_envs(self, ids: np.ndarray) -> None:
        if len(ids) == 0:
            return
        self._apply_init(ids, self._init_states(ids))
        self._start_task(ids)

    def _apply_init(self, ids: np.ndarray, init: InitStates) -> None:
        rows = np.tile(self._row0, (len(ids), 1))
        qs, vs = self.scene.qpos_index(), self.scene.qvel_index()
        rows[:, qs.start:qs.start + self.scene.char_nq] = init.qpos
        rows[:, vs.start:vs.start + self.scene.char_nv] = init.qvel
        self._states[ids] = rows
        self._steps[ids] = 0
        self._refresh_frame(ids)
        f = self._frame
        if init.hist_pos is not None:
            self.history.fill(ids, init.hist_pos, init.hist_rot, init.hist_vel, init.hist_ang)
        else:  # repeat the initial frame
            self.history.fill_repeat(ids, f.body_pos[ids], f.body_rot[ids], f.root_vel[ids], f.root_ang[ids])

    def _start_task(self, ids: np.ndarray) -> None:
        self._write_objects(self.task.reset(ids, self._frame.select(ids), self._rng))

    def _write_objects(self, resets: list[ObjectReset]) -> None:
        if not resets:
            return
        for r in resets:
            qa, va = self.scene.object_qpos[r.name], self.scene.object_qvel[r.name]
            ids = np.asarray(r.env_ids, dtype=int)
            rot = np.tile([1.0, 0, 0, 0], (len(ids), 1)) if r.rot is None else r.rot
            self._states[ids, 1 + qa.start:1 + qa.start + 3] = r.pos
            self._states[ids, 1 + qa.start + 3:1 + qa.stop] = rot
            v0 = 1 + self.scene.nq + va.start
            self._states[ids, v0:v0 + 3] = r.vel
            self._states[ids, v0 + 3:v0 + 6] = 0.0
        changed = np.unique(np.concatenate([np.asarray(r.env_ids, dtype=int).reshape(-1) for r in resets]))
        self._frame = with_objects(self._frame, self.scene, self._states, changed)
        self._frame.step = self._steps.copy()

    def _refresh_frame(self, ids: np.ndarray) -> None:
        """Rebuild the frame after the character states of envs ``ids`` were overwritten (resets).
        Only those rows are recomputed; the frame is a new object (frames are never edited), and
        its contacts are unknown (None) until the next step."""
        old = self._frame
        f = replace_rows(old, ids, self._frames_of(ids))
        f.prev_root_pos, f.step = old.prev_root_pos, self._steps.copy()
        self._frame = f

    def _frames_of(self, ids: np.ndarray) -> SimFrame:
        """The frame of envs ``ids`` from their states. Most resets start from the rest state,
        whose frame never changes: rows equal to it copy the frame computed once in ``__init__``
        (the batched forward kinematics costs about the same for 1 row as for 100)."""
        rows = self._states[ids]
        rest = (rows == self._row0).all(axis=1)
        if not rest.any():
            return frame_from_states(self.scene, rows)
        sub = self._rest_frame.select(np.zeros(len(ids), dtype=int))
        if not rest.all():
            moved = np.flatnonzero(~rest)
            sub = replace_rows(sub, moved, frame_from_states(self.scene, rows[moved]))
        return sub

    # --- stepping ----------------------------------------------------------------------
    def targets(self, actions: np.ndarray) -> np.ndarray:
        """PD targets for normalized actions: mid + half * clip(a, -1, 1)."""
        return self._mid + self._half * np.clip(actions, -1.0, 1.0)

    def _check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions, dtype=float)
        if a.shape != (self.num_envs, self.num_actions):
            raise ConfigError(f"actions must have shape ({self.num_envs}, {self.num_actions}), got {a.shape}")
        if not np.isfinite(a).all():
            rows = np.flatnonzero(~np.isfinite(a).all(axis=1))[:5].tolist()
            raise ConfigError(f"actions contain NaN or infinity (envs {rows}); expected finite values in [-1, 1]")
        return a

    def step(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Advance one 30 Hz control step; returns obs, reward, terminated, truncated, info.

        Finished envs are reset at once; ``info["final_obs"]`` holds their last observation and
        ``info["windows"]`` the feature windows ending at the post-step state (before resets).
        """
        a = self._check_actions(actions)
        prev_root = self._frame.root_pos.copy()
        t0 = self._states[:, 0].copy()
        new, sens = self.stepper.step(self._states, self.targets(a), self.substeps)
        t_expect = t0 + self.substeps * self.model.opt.timestep
        bad = ~np.isfinite(new).all(axis=1) | (np.abs(new[:, 0] - t_expect) > 1e-6) | ~np.isfinite(sens).all(axis=(1, 2))
        self._states = new
        if bad.any():
            ids = np.flatnonzero(bad)
            self.nonfinite_resets += len(ids)
            self._states[ids] = self._row0  # finite placeholder; the env restarts below
            sens = np.where(bad[:, None, None], 0.0, np.nan_to_num(sens))
            prev_root[ids] = self._row0[1:4]
        self._steps += 1
        f = frame_from_states(self.scene, self._states, sens)
        f.prev_root_pos, f.dt, f.step = prev_root, self.dt, self._steps.copy()
        self._frame = f
        self._write_objects(self.task.update(f, self._rng))
        f = self._frame
        self.history.push_frame(f, self.spec)

        obs = self._obs(f)
        reward = np.nan_to_num(np.clip(self.task.reward(f), 0.0, 1.0))
        fall = self._fell(f)
        task_fail = self.task.terminated(f)
        terminated = (fall | task_fail) & ~bad
        truncated = (self._steps >= self.max_steps) | bad
        reward[bad] = 0.0
        info = {"fall": fall & ~bad, "task_failed": task_fail & ~bad, "nonfinite": bad,
                "nonfinite_resets": self.nonfinite_resets, "episode_steps": self._steps.copy(),
                "success": self.task.success(f)}
        if self.compute_windows:
            info["windows"] = self.feature_windows()
        speed = self.task.speed_goal(f)
        if speed is not None:  # of this step's frame: the resets below replace a finished env's
            info["speed_goal"], info["speed_reached"] = speed
        done = np.flatnonzero(terminated | truncated)
        if len(done):
            info["final_obs"] = obs.copy()
            self._reset_envs(done)
            obs[done] = self._obs(self._frame, done)
        return obs, reward.astype(np.float32), terminated, truncated, info

    def _fell(self, f: SimFrame) -> np.ndarray:
        fell = np.zeros(self.num_envs, dtype=bool)
        if f.floor_contact is not None:
            fell |= (f.floor_contact & ~self.allowed_contact).any(axis=1)
        if self.min_head_height is not None:
            fell |= f.body_pos[:, self._head, 2] < self.min_head_height
        return fell

    def _obs(self, f: SimFrame, rows: np.ndarray | None = None) -> np.ndarray:
        """float32 observations of all envs, or of envs ``rows`` only (the character part is
        per-env; the task's goal arrays cover all envs, so it observes the whole frame)."""
        goal = self.task.observe(f)
        if rows is not None:
            f, goal = f.select(rows), goal[rows]
        out = np.empty((f.num_envs, self.obs_size), dtype=np.float32)
        char_obs(self.spec, f, out=out[:, :self.char_obs_size], world=self.global_obs)
        out[:, self.char_obs_size:] = goal
        return out

    # --- checkpointing -----------------------------------------------------------------
    _CHARACTER_ARRAYS = ("body_pos", "body_rot", "root_vel", "root_ang", "dof_vel")  # every frame has these
    _FRAME_ARRAYS = _CHARACTER_ARRAYS + ("floor_contact", "prev_root_pos", "step")  # the rest: after a step
    _FRAME_DICTS = ("obj_pos", "obj_rot", "obj_vel", "hits")

    def snapshot(self) -> dict[str, np.ndarray]:
        """Where every env is: simulator states, step counts, the current frame, the feature
        histories and the task's goals (the RNG's state is ``_rng.bit_generator.state``).
        ``restore`` on an env built with the same settings continues exactly from here."""
        f = self._frame
        out = {"states": self._states.copy(), "steps": self._steps.copy(),
               "nonfinite_resets": np.asarray(self.nonfinite_resets, dtype=np.int64),
               "frame.dt": np.asarray(f.dt, dtype=np.float64)}
        out |= {f"frame.{k}": np.array(getattr(f, k)) for k in self._FRAME_ARRAYS if getattr(f, k) is not None}
        out |= {f"frame.{k}.{name}": np.array(a) for k in self._FRAME_DICTS for name, a in getattr(f, k).items()}
        out |= {f"history.{k}": a for k, a in self.history.snapshot().items()}
        out |= {f"task.{k}": a for k, a in self.task.snapshot().items()}
        return out

    def restore(self, snap: dict[str, np.ndarray]) -> np.ndarray:
        """Put the envs back where ``snapshot`` found them; returns their observations. ValueError
        (naming the part) when the snapshot is of another env."""
        states = np.asarray(snap["states"], dtype=np.float64)
        if states.shape != self._states.shape:
            raise ValueError(f"env states have shape {states.shape}, this env's are {self._states.shape} "
                             f"(another number of envs, task or scene)")
        part = {p: {k[len(p) + 1:]: a for k, a in snap.items() if k.startswith(p + ".")}
                for p in ("frame", "history", "task")}
        fields = {k: np.array(part["frame"][k]) for k in self._FRAME_ARRAYS if k in part["frame"]}
        for k in self._FRAME_DICTS:
            fields[k] = {key[len(k) + 1:]: np.array(a) for key, a in part["frame"].items() if key.startswith(k + ".")}
        frame = SimFrame(dt=float(part["frame"]["dt"]), **fields)
        now, N = self._frame, self.num_envs
        want = {k: getattr(now, k).shape for k in self._CHARACTER_ARRAYS}
        want |= {"floor_contact": want["body_pos"][:2], "prev_root_pos": (N, 3), "step": (N,)}
        for k, shape in want.items():  # the character's arrays must be there; contacts and steps may not be yet
            theirs = getattr(frame, k)
            if (theirs is None and k in self._CHARACTER_ARRAYS) or (theirs is not None and theirs.shape != shape):
                raise ValueError(f"frame {k} has shape {getattr(theirs, 'shape', None)}, this env's is {shape}")
        objects = set(self.scene.object_qpos)
        for k in self._FRAME_DICTS:
            if not set(getattr(frame, k)) <= objects:
                raise ValueError(f"frame {k} names {sorted(getattr(frame, k))}; this env's scene has {sorted(objects)}")
        steps = np.asarray(snap["steps"], dtype=np.int64)
        if steps.shape != self._steps.shape:
            raise ValueError(f"env steps have shape {steps.shape}, this env's {self._steps.shape}")
        self.history.restore(part["history"])
        self.task.restore(part["task"])
        self._states = states.copy()
        self._steps = steps.copy()
        self.nonfinite_resets = int(snap["nonfinite_resets"])
        self._frame = frame
        return self._obs(frame)

    # --- views -------------------------------------------------------------------------
    def feature_windows(self) -> np.ndarray:
        """The prior's input: features of each env's last 10 frames, ``(N, 10, 114)`` float32."""
        return self.history.windows(np.float32)

    @property
    def frame(self) -> SimFrame:
        return self._frame

    @property
    def states(self) -> np.ndarray:
        """A copy of the raw MuJoCo states ``(N, [time, qpos, qvel])``."""
        return self._states.copy()

    def qpos(self, env: int = 0) -> np.ndarray:
        return self._states[env, self.scene.qpos_index()].copy()

    def markers(self, env: int = 0):
        return self.task.markers(self._frame, env)

    def close(self) -> None:
        self.stepper.close()
