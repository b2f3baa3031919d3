"""Tasks: registry, config checks, goal ranges, reward formulas, ball and box physics."""
from __future__ import annotations

import numpy as np
import pytest

from core.errors import ConfigError
from core.geom import quat
from core.sim.frames import SimFrame
from core.sim.vec_env import VecEnv
from core.tasks import make_task, task_names
from tests.test_sim_env import hold_pose


def frame(n=4, root=(0, 0, 0.9), vel=(0, 0, 0), yaw=0.0, prev=None) -> SimFrame:
    B = 15
    bp = np.zeros((n, B, 3)) + np.array(root)
    br = np.tile(quat.from_axis_angle(np.array([0, 0, 1.0]), np.array(yaw)), (n, B, 1))
    rp = bp[:, 0].copy()
    f = SimFrame(bp, br, np.tile(vel, (n, 1)).astype(float), np.zeros((n, 3)), np.zeros((n, 28)))
    f.prev_root_pos = rp - np.array(vel) / 30.0 if prev is None else prev
    return f


def test_registry_and_bad_config():
    assert {"target_speed", "steering", "target_location", "getup", "dodgeball", "carry", "imitation"} <= set(task_names())
    with pytest.raises(ConfigError, match="known tasks: .*steering"):
        make_task("jumping")
    with pytest.raises(ConfigError, match="speed_range"):
        make_task("target_speed", speed_range=(6.8, 1.2))
    with pytest.raises(ConfigError):
        make_task("dodgeball", distance_range=(-1, 5))
    with pytest.raises(ConfigError):
        make_task("target_location", weights=(0, 0, 0))
    with pytest.raises(ConfigError):
        VecEnv(2, "steering", task_config={"speed_range": "fast"})
    with pytest.raises(ConfigError, match=r"task 'target_speed' has no settings \['speed'\]; it takes \['speed_range'"):
        VecEnv(2, "target_speed", task_config={"speed": 3.0})  # a misspelt key is named, not a TypeError
    for name, setting, value in (("steering", "random_facing", "no"), ("getup", "fallen_seed", "3"),
                                 ("target_location", "weights", "abc"), ("target_speed", "scale", 10 ** 400),
                                 ("target_speed", "speed_range", [1, 10 ** 400]), ("target_speed", "speed_range", "12"),
                                 ("getup", "fallen_count", 0.5)):
        with pytest.raises(ConfigError, match=f"{name}.{setting}"):  # a config's value: never a TypeError
            make_task(name, **{setting: value})


def test_goals_within_ranges():
    rng = np.random.default_rng(0)
    n = 500
    f = frame(n)
    ts = make_task("target_speed"); ts.bind(n); ts.reset(np.arange(n), f, rng)
    assert ts.target.min() >= 1.2 and ts.target.max() <= 6.8
    st = make_task("steering"); st.bind(n); st.reset(np.arange(n), f, rng)
    assert st.speed.min() >= 0.5 and st.speed.max() <= 5.0
    np.testing.assert_allclose(np.linalg.norm(st.direction, axis=1), 1.0)
    tl = make_task("target_location"); tl.bind(n); tl.reset(np.arange(n), f, rng)
    d = np.linalg.norm(tl.target, axis=1)
    assert d.min() >= 1.0 and d.max() <= 10.0
    assert (tl._timer >= 5.0).all() and (tl._timer <= 10.0).all()


def test_target_speed_reward_and_obs():
    t = make_task("target_speed"); t.bind(2)
    t.target[:] = [3.0, 5.0]
    f = frame(2, vel=(4.0, 0, 0), yaw=np.pi / 2)
    np.testing.assert_allclose(t.reward(f), np.exp(-0.25 * np.array([1.0, 1.0])))
    np.testing.assert_allclose(t.observe(f), [[0, -3.0], [0, -5.0]], atol=1e-12)  # +x is to the right


def test_steering_reward():
    t = make_task("steering"); t.bind(3)
    t.direction[:] = [1.0, 0.0]; t.facing[:] = [0.0, 1.0]; t.speed[:] = 2.0
    f = frame(3, vel=(1.5, 0.5, 0), yaw=np.pi / 2)
    expect = 0.7 * np.exp(-0.5 * (0.5 ** 2 + 0.5 ** 2)) + 0.3 * 1.0
    np.testing.assert_allclose(t.reward(f), expect)
    back = frame(3, vel=(-1.0, 0, 0), yaw=0.0)
    np.testing.assert_allclose(t.reward(back), 0.0, atol=1e-12)  # moving away, facing sideways


def test_location_reward():
    t = make_task("target_location", weights=(0.5, 0.4, 0.1)); t.bind(2)
    t.target[:] = [[3.0, 4.0], [0.3, 0.0]]
    f = frame(2, vel=(0.6, 0.8, 0))
    r = t.reward(f)
    assert r[0] == pytest.approx(0.5 * np.exp(-12.5) + 0.4 * 1.0 + 0.1 * 0.6)
    assert r[1] == pytest.approx(0.5 * np.exp(-0.5 * 0.09) + 0.5)
    np.testing.assert_allclose(t.observe(f), [[3.0, 4.0], [0.3, 0.0]], atol=1e-12)


def test_dodgeball_and_getup_reward_formulas():
    d = make_task("dodgeball"); d.bind(1)
    f = frame(1, vel=(1.0, 0, 0))
    f.obj_pos["ball"] = np.array([[3.0, 4.0, 0.9]]); f.obj_vel["ball"] = np.zeros((1, 3))
    assert d.reward(f)[0] == pytest.approx(0.9 * (1 - np.exp(-1.5)) + 0.1 * np.exp(-1.0))
    g = make_task("getup"); g.bind(2)
    f2 = frame(2); f2.body_pos[1, :, 2] = 0.5
    np.testing.assert_allclose(g.reward(f2), [1.0, np.exp(-10 * 0.09)])


def test_ball_reaches_character_in_expected_time():
    env = VecEnv(2, "dodgeball", task_config={"relaunch_seconds": (100, 100), "aim_noise": 0.0})
    env.reset()
    hold = hold_pose(env)
    for _ in range(3):
        env.step(hold)
    ids = np.array([0, 1])
    env._write_objects([env.task.launch(ids, env.frame, env._rng, speed=20.0, distance=8.0, height=1.2)])
    torso = env.frame.body_pos[:, 1].copy()
    hit_step = None
    for k in range(1, 30):
        _, _, term, _, info = env.step(hold)
        if info["task_failed"][0]:
            hit_step = k
            break
    expected = 8.0 / 20.0 * 30  # 12 control steps, less the radii
    assert hit_step is not None and expected - 3 <= hit_step <= expected + 1
    assert term[0]
    assert np.linalg.norm(torso[0]) > 0.5  # sanity: the torso sits above the root


def test_ball_is_launched_by_timer_and_observed():
    env = VecEnv(2, "dodgeball", task_config={"relaunch_seconds": (0.1, 0.1)})
    obs, _ = env.reset()
    for _ in range(4):
        obs, *_ = env.step(hold_pose(env))
    assert np.linalg.norm(obs[:, -3:], axis=1).min() > 10.0  # flying at > 10 m/s
    assert obs.shape[1] == 146


def test_box_is_a_free_real_body():
    from core.tasks.base import ObjectReset

    env = VecEnv(1, "carry")
    env.reset()
    p = env.frame.obj_pos["box"][0].copy()
    env._write_objects([ObjectReset("box", np.array([0]), np.array([[p[0], p[1], 0.2]]), np.array([[0, 0, 4.0]]))])
    heights = []
    for _ in range(30):
        env.step(hold_pose(env))
        heights.append(env.frame.obj_pos["box"][0, 2])
    assert max(heights) > 0.8  # thrown up ...
    assert heights[-1] == pytest.approx(0.2, abs=0.01)  # ... and back resting on the floor
    assert env.markers(0)[0].kind == "box"


def test_getup_starts_lying_without_fall_termination():
    env = VecEnv(2, "getup")
    env.reset()
    assert (env.frame.root_pos[:, 2] < 0.5).all()
    for _ in range(10):
        _, rew, term, _, _ = env.step(hold_pose(env))
    assert not term.any() and (rew < 1).all()


def test_imitation_contact_bodies_are_checked_by_name():
    t = make_task("imitation", contact_bodies=["right_hand", "left_hand", "right_foot", "left_foot"], min_head_height=0)
    assert t.allowed_contact_bodies == ("right_hand", "left_hand", "right_foot", "left_foot")
    assert t.min_head_height is None  # 0: no head test
    assert make_task("imitation").allowed_contact_bodies == ("right_foot", "left_foot")
    with pytest.raises(ConfigError, match=r"imitation.contact_bodies: 'tail' is not a body of the humanoid; bodies: pelvis"):
        make_task("imitation", contact_bodies=["right_foot", "tail"])
    with pytest.raises(ConfigError, match="imitation.contact_bodies must be a list of body names"):
        make_task("imitation", contact_bodies="right_hand")
    with pytest.raises(ConfigError, match="imitation.min_head_height must be a height >= 0"):
        make_task("imitation", min_head_height=-0.1)
    with pytest.raises(ConfigError, match="has no settings"):
        make_task("imitation", contact_body=["right_hand"])
    with pytest.raises(ConfigError, match="imitation.contact_bodies must name at least one body"):
        make_task("imitation", contact_bodies=[])
    with pytest.raises(ConfigError, match="imitation.min_head_height"):
        make_task("imitation", min_head_height=True)  # not 1.0 m


def test_every_task_rebuilds_from_its_own_config():
    """config() lists each setting under the name the constructor takes, with a value it accepts."""
    for name in task_names():
        t = make_task(name)
        again = make_task(name, **t.config())
        assert again.config() == t.config(), name
    t = make_task("imitation", contact_bodies=["right_hand", "right_foot"], min_head_height=0)
    assert make_task("imitation", **t.config()).allowed_contact_bodies == ("right_hand", "right_foot")


CRAWL_CONTACTS = ["right_lower_arm", "right_hand", "left_lower_arm", "left_hand", "right_thigh", "right_shin",
                  "right_foot", "left_thigh", "left_shin", "left_foot"]


@pytest.mark.data
def test_a_crawl_starts_without_falling_only_with_its_contact_bodies(tmp_path):
    """RSI from the crawl clip puts shins, forearms and hands on the floor: with the default (feet)
    most envs end as a fall on their first step; with the crawl's bodies allowed, none does."""
    from core.motion.library import load_library
    from core.sim.state_init import reference_states

    ds = tmp_path / "crawl.toml"
    ds.write_text('name = "crawl"\n[[clips]]\nfile = "data:motions/deepmimic/motions/humanoid3d_crawl.txt"\n')
    first_step_falls = []
    for task_config in ({}, {"contact_bodies": CRAWL_CONTACTS, "min_head_height": 0}):
        env = VecEnv(32, "imitation", task_config=task_config, seed=3, num_threads=1)
        lib = load_library(ds, env.spec)
        env.state_init = lambda ids, rng: reference_states(lib, rng, len(ids), env.scene.char_nq, env.scene.char_nv)
        env.reset(seed=3)
        _, _, term, _, info = env.step(hold_pose(env))
        first_step_falls.append(info["fall"].mean())
        env.close()
    assert first_step_falls[0] > 0.5 and first_step_falls[1] == 0.0, first_step_falls
