"""The vectorized humanoid env: shapes, actions, determinism, terminations, NaN safety, resets."""
from __future__ import annotations

import numpy as np
import pytest

from core.errors import ConfigError, DataError
from core.motion.features import WINDOW
from core.sim.frames import frame_from_states
from core.sim.scene import build_scene
from core.sim.state_init import InitStates, fallen_states
from core.sim.vec_env import VecEnv


def hold_pose(env: VecEnv) -> np.ndarray:
    """Normalized actions whose PD targets are the rest pose (zero exp maps and angles)."""
    return np.tile(-env._mid / env._half, (env.num_envs, 1))


def test_shapes_and_standing():
    env = VecEnv(3, "target_speed", seed=1)
    obs, _ = env.reset()
    assert obs.shape == (3, 140 + 2) and env.char_obs_size == 140 and obs.dtype == np.float32
    for _ in range(45):
        obs, rew, term, trunc, info = env.step(hold_pose(env))
    assert not term.any() and not trunc.any()
    assert np.all(env.frame.root_pos[:, 2] > 0.8)  # the PD holds the rest pose
    assert info["windows"].shape == (3, WINDOW, 114) and env.feature_windows().shape == (3, WINDOW, 114)
    assert rew.shape == (3,) and np.all((rew >= 0) & (rew <= 1))
    for k in ("fall", "task_failed", "nonfinite", "nonfinite_resets", "episode_steps", "success"):
        assert k in info
    env.close()


def test_global_obs_keeps_world_axes():
    """global_obs: the same states observed without the heading rotation. Joint channels, dof velocities
    and the height agree with the heading-frame observation; the root's velocities are the heading-frame
    ones turned back by the character's heading."""
    from core.geom import quat

    envs = [VecEnv(4, "imitation", seed=3, global_obs=g) for g in (False, True)]
    rng = np.random.default_rng(0)
    for env in envs:
        env.reset(seed=5)
    acts = rng.uniform(-1, 1, (6, 4, 28))
    for a in acts:
        (h, *_), (w, *_) = (env.step(a) for env in envs)
    f = envs[0].frame
    np.testing.assert_array_equal(envs[1].frame.root_pos, f.root_pos)  # the same physics
    assert np.abs(quat.heading(f.root_rot)).max() > 0.05  # turned, so the two frames differ
    j0, k0 = 13, 13 + 6 * 14 + 28
    np.testing.assert_allclose(w[:, [0]], h[:, [0]])
    np.testing.assert_allclose(w[:, j0:k0], h[:, j0:k0])
    turn = quat.yaw_quat(quat.heading(f.root_rot))
    for cols in (slice(7, 10), slice(10, 13)):  # root linear and angular velocity
        np.testing.assert_allclose(w[:, cols], quat.rotate(turn, h[:, cols].astype(float)), atol=1e-5)
    keys_w, keys_h = w[:, k0:k0 + 15].reshape(4, 5, 3), h[:, k0:k0 + 15].reshape(4, 5, 3).astype(float)
    np.testing.assert_allclose(keys_w, quat.rotate(turn[:, None], keys_h), atol=1e-5)
    np.testing.assert_allclose(w[:, 1:7], quat.to_tan_norm(f.root_rot), atol=1e-6)
    assert np.abs(w[:, 7:10] - h[:, 7:10]).max() > 1e-3
    for env in envs:
        env.close()
    with pytest.raises(ConfigError, match="global_obs"):
        VecEnv(1, "imitation", global_obs="yes")


def test_fk_matches_mujoco():
    import mujoco

    env = VecEnv(2, "imitation")
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(rng.uniform(-1, 1, (2, 28)))
    d = mujoco.MjData(env.model)
    d.qpos[:] = env.qpos(1)
    mujoco.mj_kinematics(env.model, d)
    np.testing.assert_allclose(env.frame.body_pos[1], d.xpos[1:16], atol=1e-9)
    np.testing.assert_allclose(env.frame.body_rot[1], d.xquat[1:16], atol=1e-9)


def test_bad_actions_raise():
    env = VecEnv(2, "imitation")
    env.reset()
    with pytest.raises(ConfigError, match=r"\(2, 28\)"):
        env.step(np.zeros((2, 27)))
    a = np.zeros((2, 28))
    a[1, 3] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        env.step(a)


def test_bad_config():
    with pytest.raises(ConfigError, match="30 Hz"):
        VecEnv(2, substeps=3, timestep=1 / 120)
    with pytest.raises(ConfigError):
        VecEnv(0)
    VecEnv(2, substeps=10, timestep=1 / 300).step(np.zeros((2, 28)))


def test_mjcf_without_required_body(tmp_path):
    from core.character.humanoid import MJCF_PATH

    text = MJCF_PATH.read_text().replace('name="head"', 'name="skull"', 1)
    bad = tmp_path / "bad.xml"
    bad.write_text(text)
    with pytest.raises(DataError, match="head"):
        VecEnv(2, mjcf_path=bad)
    nofloor = tmp_path / "nofloor.xml"
    nofloor.write_text(MJCF_PATH.read_text().replace('name="floor"', 'name="ground"'))
    with pytest.raises(DataError, match="floor"):
        build_scene((), nofloor)


@pytest.mark.parametrize("task", ["target_speed", "steering", "target_location", "dodgeball", "carry", "getup",
                                  "imitation"])
def test_a_restored_env_steps_on_exactly(task):
    """snapshot, then restore into another env (other seed, reset): both step on identically, with
    the goals, objects, episode ends and feature windows of every task."""
    a, b = VecEnv(6, task, seed=3, num_threads=2), VecEnv(6, task, seed=99, num_threads=2)
    try:
        rng = np.random.default_rng(0)
        obs, _ = a.reset()
        for _ in range(40):
            obs, *_ = a.step(rng.uniform(-0.1, 0.1, (6, a.num_actions)))
        snap = a.snapshot()
        b.reset()
        np.testing.assert_array_equal(b.restore(snap), obs)
        b._rng.bit_generator.state = a._rng.bit_generator.state  # what the trainer's header carries
        for _ in range(60):
            act = rng.uniform(-0.1, 0.1, (6, a.num_actions))
            (oa, ra, ta, tra, ia), (ob, rb, tb, trb, ib) = a.step(act), b.step(act)
            for x, y in ((oa, ob), (ra, rb), (ta, tb), (tra, trb), (ia["windows"], ib["windows"])):
                np.testing.assert_array_equal(x, y)
        small = VecEnv(4, task, seed=0)
        try:
            with pytest.raises(ValueError, match="env states have shape"):
                small.restore(snap)
        finally:
            small.close()
    finally:
        a.close()
        b.close()


def test_determinism_any_thread_count():
    def run(threads):
        env = VecEnv(6, "steering", seed=7, num_threads=threads)
        env.reset()
        rng = np.random.default_rng(3)
        out = []
        for _ in range(40):
            o, r, te, tr, _ = env.step(rng.uniform(-1, 1, (6, 28)))
            out.append((o, r, te, tr))
        env.close()
        return out

    a, b, c = run(2), run(2), run(1)
    for x, y, z in zip(a, b, c):
        for u, v, w in zip(x, y, z):
            np.testing.assert_array_equal(u, v)
            np.testing.assert_array_equal(u, w)


def test_fall_terminates():
    env = VecEnv(2, "target_speed")
    env.reset()
    fell_at = None
    for t in range(120):  # zero actions bend the knees 90 degrees: the character collapses
        _, _, term, _, info = env.step(np.zeros((2, 28)))
        if term[0]:
            fell_at = t
            assert info["fall"][0] and "final_obs" in info
            break
    assert fell_at is not None and fell_at > 3
    assert env.frame.root_pos[0, 2] > 0.8  # auto-reset to standing


def test_time_limit_truncates():
    env = VecEnv(2, "target_speed", episode_seconds=0.5)
    env.reset()
    for t in range(15):
        _, _, term, trunc, _ = env.step(hold_pose(env))
    assert trunc.all() and not term.any()


def test_nonfinite_state_is_reset_and_counted():
    env = VecEnv(3, "target_speed")
    env.reset()
    env._states[1, 1 + 7 + 4] = 1e300  # a joint velocity that explodes the integrator
    env._states[1, 1 + env.scene.nq + 10] = np.inf
    obs, rew, term, trunc, info = env.step(hold_pose(env))
    assert info["nonfinite"][1] and info["nonfinite_resets"] == 1 and trunc[1] and not info["nonfinite"][0]
    assert np.isfinite(obs).all() and np.isfinite(rew).all() and np.isfinite(env.states).all()


def test_random_actions_no_nan_escapes():
    env = VecEnv(64, "steering", seed=0)
    obs, _ = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(160):  # 10k env steps
        obs, rew, term, trunc, info = env.step(rng.uniform(-1, 1, (64, 28)))
        assert np.isfinite(obs).all() and np.isfinite(rew).all() and np.isfinite(info["windows"]).all()
    assert np.isfinite(env.states).all()
    env.close()


def test_reset_to_with_history():
    env = VecEnv(2, "imitation")
    env.reset()
    q = np.tile(np.array(env.model.qpos0), (1, 1))
    q[0, 0] = 2.0
    W, B = WINDOW, env.spec.num_bodies
    f = frame_from_states(env.scene, np.concatenate([[[0.0]], q, np.zeros((1, env.scene.nv))], axis=1))
    hp = np.repeat(f.body_pos[:, None], W, axis=1)
    hp[:, :, :, 0] -= np.linspace(0.9, 0.0, W)[None, :, None]  # walked 0.9 m along +x
    init = InitStates(q, np.zeros((1, env.scene.nv)), hp, np.repeat(f.body_rot[:, None], W, 1),
                      np.zeros((1, W, 3)), np.zeros((1, W, 3)))
    env.reset_to([1], init)
    assert env.frame.root_pos[1, 0] == pytest.approx(2.0)
    win = env.feature_windows()
    assert win[1, 0, 0] == pytest.approx(-0.9) and win[0, 0, 0] == pytest.approx(0.0)
    with pytest.raises(ConfigError):
        env.reset_to([0, 1], init)


def test_fallen_states_lie_and_are_cached():
    a = fallen_states(8, seed=1)
    b = fallen_states(8, seed=1)
    np.testing.assert_array_equal(a.qpos, b.qpos)
    assert np.all(a.qpos[:, 2] < 0.5) and np.isfinite(a.qpos).all()
