"""The gymnasium vector-env face of the simulator."""
import numpy as np

from core.sim.gym_api import GymVecEnv


def test_gymnasium_vector_api_round_trip():
    env = GymVecEnv(4, "target_speed", seed=3)
    assert env.single_observation_space.shape == (env.env.obs_size,)
    assert env.action_space.shape == (4, 28)
    obs, info = env.reset(seed=3)
    assert obs.shape == (4, env.env.obs_size) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    saw_final = False
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, (4, 28)))
        assert obs.shape == (4, env.env.obs_size) and r.shape == (4,) and term.dtype == bool
        assert np.isfinite(obs).all() and np.all((r >= 0) & (r <= 1))
        if "_final_obs" in info:
            saw_final = True
            for i in np.flatnonzero(info["_final_obs"]):
                assert info["final_obs"][i].shape == (env.env.obs_size,)
    assert saw_final  # random actions make the humanoid fall within 2 s
    env.close()
