"""VecEnv's per-step numpy pipeline reproduces a recorded run exactly (physics replayed).

Why a recording: the env's outputs (observations, rewards, terminations, resets, the prior's
feature windows, the frame tasks read) are a long chain of batched rotation math that gets
tuned for speed. ``tests/data/vec_env_replay.npz`` holds one short run per case, recorded
from the implementation before it was optimised: the physics states MuJoCo returned each
step (so replay needs no MuJoCo stepping and does not depend on its floating point across
CPUs), and everything the env produced from them. The test swaps the env's stepper for one
that hands back the recorded physics and requires the env to produce the same numbers:
float64 to 1e-12, float32 outputs to one unit in the last place.

Each case has random actions (falls, auto-resets), a short time limit (truncations), one env
whose physics is made non-finite mid-run (the reset-and-count path) and one ``reset_to`` with
a 10-frame history (the RSI/GSI path). Re-record only for an intended change of results:
``.venv/bin/python tests/test_vec_env_replay.py --record``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

if __name__ == "__main__":  # --record runs from the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.motion.features import WINDOW  # noqa: E402
from core.sim.frames import frame_from_states  # noqa: E402
from core.sim.state_init import InitStates  # noqa: E402
from core.sim.vec_env import VecEnv  # noqa: E402

DATA = Path(__file__).parent / "data" / "vec_env_replay.npz"
STEPS = 40
STORE_EVERY = 8  # windows and frames are stored every 8th step and at the special steps (file size)
POISON = (12, 1)  # (step, env): physics made non-finite
RESET_TO = (21, 0)  # (step, env): reset_to with a history, before that step
CASES = {
    "target_location": dict(task="target_location", seed=11, task_config=None),
    "dodgeball": dict(task="dodgeball", seed=3, task_config={"relaunch_seconds": (0.2, 0.6)}),
    "carry": dict(task="carry", seed=8, task_config=None),
}
N = 3
FRAME_FIELDS = ("body_pos", "body_rot", "root_vel", "root_ang", "dof_vel", "floor_contact", "prev_root_pos", "step")
INFO_FIELDS = ("fall", "task_failed", "nonfinite", "nonfinite_resets", "episode_steps", "success")


class _Recorder:
    """Wraps the real stepper; keeps its inputs and outputs, and poisons one env once."""

    def __init__(self, inner):
        self.inner, self.calls = inner, []

    def step(self, states, ctrl, substeps):
        new, sens = self.inner.step(states, ctrl, substeps)
        if len(self.calls) == POISON[0]:
            new = new.copy()
            new[POISON[1], 5] = np.nan
        self.calls.append((new.copy(), sens.copy()))
        return new, sens

    def close(self):
        self.inner.close()


class _Replayer:
    """Hands back the recorded physics, step by step."""

    def __init__(self, states_out, sens):
        self.states_out, self.sens, self.k = states_out, sens, 0

    def step(self, states, ctrl, substeps):
        self.k += 1
        return self.states_out[self.k - 1].copy(), self.sens[self.k - 1].copy()

    def close(self):
        pass


def _history_init(env: VecEnv) -> InitStates:
    """One standing state 2 m along +x that walked 0.9 m over its 10-frame history, turned 30 degrees."""
    q = np.array(env.model.qpos0)[None, :env.scene.char_nq].copy()
    q[0, 0] = 2.0
    q[0, 3:7] = [np.cos(np.pi / 12), 0.0, 0.0, np.sin(np.pi / 12)]
    scene_q = np.tile(np.array(env.model.qpos0), (1, 1))
    scene_q[:, :env.scene.char_nq] = q
    st = np.concatenate([[[0.0]], scene_q, np.zeros((1, env.scene.nv))], axis=1)
    f = frame_from_states(env.scene, st)
    hp = np.repeat(f.body_pos[:, None], WINDOW, axis=1)
    hp[:, :, :, 0] -= np.linspace(0.9, 0.0, WINDOW)[None, :, None]
    vel = np.tile([0.9, 0.1, 0.0], (1, WINDOW, 1))
    ang = np.tile([0.0, 0.2, 0.5], (1, WINDOW, 1))
    qvel = np.zeros((1, env.scene.char_nv))
    qvel[0, :3] = vel[0, -1]
    return InitStates(q, qvel, hp, np.repeat(f.body_rot[:, None], WINDOW, 1), vel, ang)


def _frame_arrays(env: VecEnv) -> dict:
    """The frame tasks read; a field that is None (e.g. contacts right after a reset) is stored
    as zeros plus a ``.none`` flag, so every step has the same keys and shapes."""
    f, B = env.frame, env.spec.num_bodies
    blank = {"floor_contact": np.zeros((N, B), bool), "prev_root_pos": np.zeros((N, 3)),
             "step": np.zeros(N, np.int64)}
    out = {}
    for k in FRAME_FIELDS:
        v = getattr(f, k)
        out[k + ".none"] = v is None
        out[k] = blank[k] if v is None else v
    for o in env.scene.objects:
        for group in ("obj_pos", "obj_rot", "obj_vel"):
            out[f"{group}.{o.name}"] = getattr(f, group)[o.name]
        hit = f.hits.get(o.name)
        out[f"hits.{o.name}.none"] = hit is None
        out[f"hits.{o.name}"] = np.zeros(N, bool) if hit is None else hit
    return out


def run_case(case: dict, stepper_hook) -> dict[str, np.ndarray]:
    """Run one case; ``stepper_hook(env)`` installs a recording or replaying stepper."""
    env = VecEnv(N, case["task"], case["task_config"], seed=case["seed"], episode_seconds=0.8)
    stepper_hook(env)
    rng = np.random.default_rng(case["seed"] + 100)
    rec: dict[str, list] = {}
    add = lambda k, v: rec.setdefault(k, []).append(np.array(v, copy=True))  # noqa: E731
    obs, _ = env.reset()
    add("reset.obs", obs)
    add("reset.windows", env.history.windows())
    for t in range(STEPS):
        if t == RESET_TO[0]:
            add("reset_to.obs", env.reset_to([RESET_TO[1]], _history_init(env)))
            add("reset_to.windows", env.history.windows())
        obs, rew, term, trunc, info = env.step(rng.uniform(-1, 1, (N, env.num_actions)))
        for k, v in (("obs", obs), ("reward", rew), ("terminated", term), ("truncated", trunc)):
            add(k, v)
        for k in INFO_FIELDS:
            add("info." + k, info[k])
        stored = t % STORE_EVERY == 0 or t in (POISON[0], RESET_TO[0], STEPS - 1)
        if stored:  # what the prior scores: windows ending at the post-step states
            add(f"info.windows@{t}", info["windows"])
        has_final = "final_obs" in info
        add("has_final", has_final)
        add("final_obs", info["final_obs"] if has_final else np.full_like(obs, np.nan))
        if t in (POISON[0], RESET_TO[0], STEPS - 1):  # after the auto-resets refilled histories
            add(f"windows@{t}", env.history.windows())
        if stored:
            for k, v in _frame_arrays(env).items():
                add(f"frame.{k}@{t}", v)
    env.close()
    return {k: np.stack(v) for k, v in rec.items()}


def record(path: Path = DATA) -> None:
    data = {}
    for name, case in CASES.items():
        recorders = []

        def hook(env):
            env.stepper = _Recorder(env.stepper)
            recorders.append(env.stepper)

        out = run_case(case, hook)
        calls = recorders[0].calls
        for i, part in enumerate(("stepper.states_out", "stepper.sens")):
            out[part] = np.stack([c[i] for c in calls])
        for k, v in out.items():
            data[f"{name}/{k}"] = v
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **data)


def _load(name: str) -> dict[str, np.ndarray]:
    with np.load(DATA) as z:
        return {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(name + "/")}


def _compare(key: str, got: np.ndarray, want: np.ndarray) -> None:
    assert got.shape == want.shape, f"{key}: shape {got.shape} != recorded {want.shape}"
    assert got.dtype == want.dtype, f"{key}: dtype {got.dtype} != recorded {want.dtype}"
    if got.dtype == np.float32:  # float64 math cast at the end: allow one rounding flip
        np.testing.assert_array_max_ulp(got, want, maxulp=1)
    elif got.dtype.kind == "f":
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=key, equal_nan=True)
    else:
        np.testing.assert_array_equal(got, want, err_msg=key)


@pytest.mark.parametrize("name", list(CASES))
def test_env_reproduces_recorded_run(name):
    want = _load(name)
    assert want, f"no recording for {name!r} in {DATA}; run this file with --record"

    def hook(env):
        env.stepper = _Replayer(want["stepper.states_out"], want["stepper.sens"])

    got = run_case(CASES[name], hook)
    assert got["has_final"].any() and got["info.nonfinite"].any(), "the case should cover resets and a blow-up"
    assert set(got) == {k for k in want if not k.startswith("stepper.")}
    for key, w in want.items():
        if not key.startswith("stepper."):
            _compare(key, got[key], w)


if __name__ == "__main__":
    if "--record" not in sys.argv:
        sys.exit("usage: python tests/test_vec_env_replay.py --record")
    record()
    print(f"wrote {DATA} ({DATA.stat().st_size / 1e3:.0f} kB)")


@pytest.mark.parametrize("task", ["target_location", "carry"])
def test_partial_frame_refresh_equals_full_rebuild(task):
    """Resets recompute only the reset envs' rows (and reuse the rest pose's frame): a batch of
    resets mixing rest-pose and other states gives the frame ``frame_from_states`` builds anew."""
    env = VecEnv(6, task, seed=4)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(8):
        env.step(rng.uniform(-1, 1, (6, env.num_actions)))
    init = _history_init(env)
    q = np.repeat(init.qpos, 3, axis=0)
    q[1] = np.array(env.model.qpos0)[:env.scene.char_nq]  # the rest pose, between two others
    q[2, 0] = -1.0
    mixed = InitStates(q, np.zeros((3, env.scene.char_nv)))
    env.reset_to([4, 1, 2], mixed)
    want = frame_from_states(env.scene, env.states)
    got = env.frame
    for k in ("body_pos", "body_rot", "root_vel", "root_ang", "dof_vel"):
        np.testing.assert_array_equal(getattr(got, k), getattr(want, k), err_msg=k)
    for group in ("obj_pos", "obj_rot", "obj_vel"):
        for name, v in getattr(want, group).items():
            np.testing.assert_array_equal(getattr(got, group)[name], v, err_msg=f"{group}.{name}")
    np.testing.assert_array_equal(env.reset_to([3], init), env._obs(frame_from_states(env.scene, env.states)))
