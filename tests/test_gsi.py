"""GSI: feature windows back to valid simulator states; states from a trained prior are sane; the
buffer refreshes during training."""
from pathlib import Path

import mujoco
import numpy as np
import pytest

from core.character.humanoid import humanoid
from core.character.mujoco_pose import qpos_to_pose
from core.geom import quat
from core.motion.deepmimic import load_deepmimic
from core.motion.features import feature_layout, motion_windows, window_features
from core.prior.gsi import GSIBuffer, _lowest_point, windows_to_states


def _model(spec):
    return mujoco.MjModel.from_xml_path(str(spec.mjcf_path))


def test_real_windows_invert_to_their_poses(shared_data):
    spec = humanoid()
    layout = feature_layout(spec)
    m = load_deepmimic(shared_data / "motions/deepmimic/motions/humanoid3d_run.txt").resampled(30)
    w = motion_windows(m, spec)
    model = _model(spec)
    st = windows_to_states(spec, layout, w, model)
    # Re-extracting features from the recovered history reproduces the window's pose channels.
    again = window_features(spec, st.hist_pos, st.hist_rot, st.hist_vel, st.hist_ang)
    pose = np.r_[layout.slice("root_rot").start:layout.slice("key_pos").stop]
    np.testing.assert_allclose(again[..., pose], w[..., pose], atol=1e-6)
    # The last frame's joints equal the clip's joints at that frame.
    _, _, jr = qpos_to_pose(spec, st.qpos)
    dots = np.abs(np.sum(jr * m.joint_rot[9:9 + len(w)], axis=-1))
    assert np.all(dots > 1 - 1e-6)


def test_states_are_valid_and_physics_stays_finite(shared_data):
    spec = humanoid()
    layout = feature_layout(spec)
    m = load_deepmimic(shared_data / "motions/deepmimic/motions/humanoid3d_cartwheel.txt").resampled(30)
    w = motion_windows(m, spec, stride=4)
    # Corrupt some windows the way a sampler might: noise in every channel.
    rng = np.random.default_rng(0)
    w = w + rng.normal(scale=0.3, size=w.shape)
    model = _model(spec)
    st = windows_to_states(spec, layout, w, model)
    data = mujoco.MjData(model)
    full = np.tile(model.qpos0, (len(st), 1))
    full[:, :st.qpos.shape[1]] = st.qpos
    assert np.all(_lowest_point(model, data, full) >= -0.02)  # at most 2 cm into the floor
    for j, joint in enumerate(spec.joints):
        if joint.kind == "hinge":
            a = st.qpos[:, joint.qpos_slice][:, 0]
            lo, hi = joint.limits[0]
            assert np.all((a >= lo - 1e-9) & (a <= hi + 1e-9)), joint.name
        elif joint.kind == "ball":
            limit = model.jnt_range[model.joint(joint.name).id][1]
            assert np.all(quat.angle(st.qpos[:, joint.qpos_slice]) <= limit + 1e-6), joint.name
    for i in range(0, len(st), max(1, len(st) // 4)):
        data.qpos[:] = full[i]
        data.qvel[:] = 0
        data.qvel[:st.qvel.shape[1]] = st.qvel[i]
        data.ctrl[:] = 0
        for _ in range(int(2.0 / model.opt.timestep)):
            mujoco.mj_step(model, data)
        assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()


# --- GSI from a really trained prior, as the trainer uses it -------------------------------
ROOT = Path(__file__).resolve().parent.parent
FOOT_BODIES = ("right_foot", "left_foot")
# Speeds no start state should have (the fastest DeepMimic clip peaks at 4.6 m/s, 12 rad/s, 30.5 rad/s).
ROOT_SPEED, ROOT_SPIN, JOINT_SPEED = 10.0, 20.0, 30.0


@pytest.fixture(scope="module")
def walk_prior(tmp_path_factory, shared_data):
    """A small prior really trained on the DeepMimic walk (~30 s on one thread). Good enough that
    correct GSI gives standing, grounded, calm states (an untrained net gives none of these)."""
    from core.diffusion.train import TrainConfig, train_prior

    cfg = TrainConfig(dataset=str(ROOT / "resources/datasets/clip_walk.toml"),
                      out=str(tmp_path_factory.mktemp("walk_prior")), steps=2000, batch=32, width=128, layers=1,
                      heads=2, lr=2e-3, ema_start=1000, ema_every=1, holdout=0.0, eval_every=2000,
                      checkpoint_every=2000, log_every=2000, progress_bar=False, threads=1, seed=0)
    res = train_prior(cfg)
    return res.prior, str(Path(cfg.out) / "prior.safetensors")


def _env(n):
    from core.sim.vec_env import VecEnv

    return VecEnv(n, task="target_speed", seed=0, num_threads=1)


def sanity_problems(env, st, steps: int = 10) -> list[str]:
    """What a user would call broken about these start states (empty = physically sane)."""
    import mujoco

    problems = []
    arrays = dict(qpos=st.qpos, qvel=st.qvel, hist_pos=st.hist_pos, hist_rot=st.hist_rot,
                  hist_vel=st.hist_vel, hist_ang=st.hist_ang)
    problems += [f"{k} not finite" for k, v in arrays.items() if not np.isfinite(v).all()]
    if problems:
        return problems
    n, model = len(st), env.model
    h = st.qpos[:, 2]
    if not ((h > 0.5) & (h < 1.2)).all():
        problems.append(f"root height outside 0.5..1.2 m ({h.min():.2f}..{h.max():.2f})")
    up = quat.rotate(st.qpos[:, 3:7], np.broadcast_to([0, 0, 1.0], (n, 3)))[:, 2]
    if np.mean(up > 0.9) < 0.9:
        problems.append(f"not upright: pelvis up-axis z > 0.9 in only {np.mean(up > 0.9):.0%}")
    data = mujoco.MjData(model)
    full = np.tile(model.qpos0, (n, 1))
    full[:, :st.qpos.shape[1]] = st.qpos
    low = _lowest_point(model, data, full)
    if (low < -0.02).any():
        problems.append(f"{int((low < -0.02).sum())} states more than 2 cm into the floor")
    feet = [model.body(b).id for b in FOOT_BODIES]
    foot_z = np.empty(n)
    for i in range(n):
        data.qpos[:] = full[i]
        mujoco.mj_kinematics(model, data)
        foot_z[i] = data.xpos[feet, 2].min()
    # A walking character always has a foot down: its ankle frame is ~5-10 cm up at stance.
    if np.mean(foot_z < 0.15) < 0.9:
        problems.append(f"feet off the floor: a foot within 15 cm in only {np.mean(foot_z < 0.15):.0%}")
    v, w = np.linalg.norm(st.qvel[:, :3], axis=1), np.linalg.norm(st.qvel[:, 3:6], axis=1)
    joint = max((np.linalg.norm(st.qvel[:, j.dof_slice], axis=1).max() for j in env.spec.joints if j.num_dofs),
                default=0.0)
    if v.max() > ROOT_SPEED + 1e-6 or w.max() > ROOT_SPIN + 1e-6 or joint > JOINT_SPEED + 1e-6:
        problems.append(f"unbounded velocities (root {v.max():.1f} m/s, spin {w.max():.1f} rad/s, joint {joint:.1f})")
    if np.mean(v < 3.0) < 0.9:
        problems.append(f"not walking pace: root speed < 3 m/s in only {np.mean(v < 3.0):.0%}")

    obs = env.reset_to(np.arange(n), st)
    if not np.isfinite(obs).all():
        problems.append("non-finite observations after reset_to")
    if np.abs(env.frame.body_pos[:, 0] - st.qpos[:, :3]).max() > 1e-6:
        problems.append("reset_to did not place the characters at the given states")
    # Zero actions (PD targets mid-range) for a third of a second. The PD pull alone gives joints up
    # to ~70 rad/s and the root what it started with; a blown-up simulation goes non-finite or far beyond.
    blown, done = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    root_fastest = joint_fastest = 0.0
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(np.zeros((n, env.num_actions)))
        blown |= info["nonfinite"]
        done |= term | trunc  # reset envs start over from elsewhere: judge only the first episode
        live = ~done
        if live.any():
            f = env.frame
            root_fastest = max(root_fastest, float(np.linalg.norm(f.root_vel[live], axis=1).max()))
            joint_fastest = max(joint_fastest, float(np.abs(f.dof_vel[live]).max()))
    if blown.any() or env.nonfinite_resets:
        problems.append(f"{int(blown.sum())} of {n} characters blew up (non-finite) within {steps} steps")
    elif root_fastest > 1.5 * ROOT_SPEED or joint_fastest > 200.0:
        problems.append(f"exploding: root {root_fastest:.0f} m/s, a joint {joint_fastest:.0f} rad/s within {steps} steps")
    return problems


def test_gsi_states_from_a_trained_prior_are_physically_sane(walk_prior):
    from core.prior.gsi import GSIBuffer

    prior, _ = walk_prior
    env = _env(64)
    try:
        buf = GSIBuffer(prior, env.spec, env.model, size=64, refresh_count=16, batch=64, seed=0)  # DDPM, as training
        assert sanity_problems(env, buf.states) == []
    finally:
        env.close()


def _untrained_prior():
    import torch

    from core.diffusion.denoiser import Denoiser, DenoiserConfig
    from core.diffusion.prior import Prior
    from core.diffusion.schedule import NoiseSchedule
    from core.motion.features import FeatureNormalizer

    torch.manual_seed(0)
    net = Denoiser(DenoiserConfig(width=32, layers=1, heads=2, mlp_ratio=2, time_channels=32)).eval()
    return Prior(denoiser=net, normalizer=FeatureNormalizer(np.zeros(114), np.ones(114)),
                 layout=feature_layout(humanoid()), schedule=NoiseSchedule(50), styles=[])


def test_the_sanity_checks_catch_an_untrained_prior():
    """The same checks on a net that learned nothing: they must complain (so the test above can fail)."""
    from core.prior.gsi import GSIBuffer

    prior = _untrained_prior()
    env = _env(16)
    try:
        buf = GSIBuffer(prior, env.spec, env.model, size=16, refresh_count=4, batch=16, seed=0)
        problems = sanity_problems(env, buf.states)
    finally:
        env.close()
    assert problems and not any("unbounded" in p or "not finite" in p for p in problems), problems


def test_a_seed_decides_the_buffer_and_nearby_seeds_share_no_states():
    """Seed 0 twice gives one buffer; seed 8 (one batch further) shares none of its states: with each
    batch's noise seeded by seed + index, seed 8's first batch was seed 0's second."""
    from core.prior.gsi import GSIBuffer

    prior = _untrained_prior()
    env = _env(4)
    try:
        a, b, c = (GSIBuffer(prior, env.spec, env.model, size=16, refresh_count=4, batch=8, steps=2,
                             sampler="ddim", seed=s).states for s in (0, 0, 8))
    finally:
        env.close()
    np.testing.assert_array_equal(a.qpos, b.qpos)
    shared = (np.abs(a.qpos[:, None] - c.qpos[None]).max(axis=2) < 1e-9).sum()
    assert shared == 0, shared


def test_a_buffer_is_rebuilt_from_its_position():
    """What a resumed run's buffer holds: the same states in the same slots as the buffer it
    continues, after refreshes that wrapped around it and batches that split its fills."""
    from core.prior.gsi import GSIBuffer

    prior = _untrained_prior()
    env = _env(4)
    try:
        def buffer(seed=2):
            return GSIBuffer(prior, env.spec, env.model, size=10, refresh_count=4, batch=3, steps=2,
                             sampler="ddim", seed=seed)

        ran = buffer()
        for refreshes in range(5):
            again = buffer()
            again.restore(ran.position())
            assert again.position() == ran.position()
            for name in ("qpos", "qvel", "hist_pos", "hist_rot", "hist_vel", "hist_ang"):
                np.testing.assert_array_equal(getattr(again.states, name), getattr(ran.states, name), name)
            ran.refresh()
        assert not np.array_equal(buffer().states.qpos, ran.states.qpos)  # it did move on
        with pytest.raises(ValueError, match="does not fit a buffer of 10 refreshed by 4"):
            buffer().restore({"generated": 13, "next": 0})
    finally:
        env.close()


def test_gsi_buffer_refreshes_during_training(walk_prior, tmp_path):
    """Reference: 4096 states, 1024 (a quarter) regenerated every 50 iterations; ours: gsi_size and gsi_every."""
    from core.jobs.run_record import wall_seconds
    from core.rl.config import TrainerConfig
    from core.rl.trainer import Trainer

    _, path = walk_prior
    cfg = TrainerConfig(out=str(tmp_path / "run"), task="target_speed", prior=path, state_init="gsi", gsi_size=8,
                        gsi_every=2, iterations=4, num_envs=4, rollout_steps=8, checkpoint_every=10, threads=1,
                        ppo=dict(actor_hidden=[16], critic_hidden=[16]))
    t = Trainer(cfg)
    assert t.env.state_init is t.gsi and t.gsi.refresh_count == 2 and t.gsi.generated == 0  # sampled at first use
    first = t.gsi.states.qpos.copy()
    assert t.gsi.generated == 8
    # The envs start from the buffer: every character's root pose is one of the generated states.
    t.env.reset()
    for q in t.env.frame.body_pos[:, 0]:
        assert np.isclose(first[:, :3], q, atol=1e-6).all(axis=1).any()
    seen = {}

    def record(row):
        seen[row["iteration"]] = (t.gsi.generated, t.gsi.states.qpos.copy())
        # a refresh is part of its iteration: samples/s and the run's CPU hours count its time
        parts = row["time_rollout"] + row["time_reward"] + row["time_update"] + row["time_gsi"]
        assert row["sps"] == pytest.approx(cfg.samples_per_iteration / parts, rel=1e-6)
        # the start (here the first fill of the buffer) goes to the first row's CPU time, not to its sps
        assert (row["time_setup"] > 0) == (row["iteration"] == 1)
        assert wall_seconds(row) == pytest.approx(parts + row["time_setup"], rel=1e-9)
        return True

    t.run_loop(record)
    assert {i: g for i, (g, _) in seen.items()} == {1: 8, 2: 10, 3: 10, 4: 12}

    def changed(q):
        return set(np.flatnonzero(~np.isclose(q, first).all(axis=1)))

    assert changed(seen[1][1]) == set()
    assert changed(seen[2][1]) == {0, 1}  # the oldest quarter, in ring-buffer order
    assert changed(seen[4][1]) == {0, 1, 2, 3}
    env = _env(8)
    try:  # the refreshed states are as sane as the first ones
        assert sanity_problems(env, t.gsi.states) == []
    finally:
        env.close()


def test_prefetched_refreshes_put_the_same_states_in_the_same_slots(walk_prior):
    """prefetch samples the next refresh on a helper thread: after each refresh the buffer is the one
    refresh alone makes; a restore drops what was sampled for the old position."""
    prior, _ = walk_prior
    env = _env(4)
    try:
        def buffer():
            return GSIBuffer(prior, env.spec, env.model, size=8, refresh_count=3, batch=4, seed=5)

        inline, ahead = buffer(), buffer()
        ahead.prefetch()  # before the first fill there is nothing to sample ahead of
        assert ahead._ahead is None
        assert len(inline.states) == len(ahead.states) == 8  # the first fills

        def same():
            assert ahead.position() == inline.position()
            for name in GSIBuffer._FIELDS:
                assert np.array_equal(getattr(ahead.states, name), getattr(inline.states, name)), name

        def sampled_again(start, n):
            raise AssertionError("refresh sampled what prefetch had sampled")

        for k in range(3):
            ahead.prefetch()
            ahead.prefetch()  # one under way: a second call starts nothing
            assert ahead._ahead is not None and ahead._ahead.start == ahead.generated and ahead.prefetches == k + 1
            ahead._ahead._thread.join()  # done by the time of the refresh
            inline.refresh()
            ahead._sample = sampled_again  # the helper thread held the real one
            ahead.refresh()
            del ahead._sample
            assert ahead._ahead is None and ahead.served_ahead == k + 1
            same()
        # Not done by the refresh: it is told to stop and the refresh samples the same states itself.
        ahead.prefetch()
        pending = ahead._ahead
        pending.done = lambda: False
        inline.refresh()
        ahead.refresh()
        assert ahead.served_ahead == 3 and pending._cancel.is_set()
        same()
        ahead.prefetch()  # sampled for 3 states, and the refresh asks for 2: not taken
        ahead._ahead._thread.join()
        inline.refresh_count = ahead.refresh_count = 2
        inline.refresh()
        ahead.refresh()
        assert ahead.served_ahead == 3
        same()
        ahead.prefetch()
        pending = ahead._ahead
        ahead.restore(inline.position())
        assert ahead._ahead is None and not pending._thread.is_alive()  # stopped, not left running
        ahead.prefetch()
        pending = ahead._ahead
        ahead.close()
        assert ahead._ahead is None and not pending._thread.is_alive()
        # A stop ends a long sampling at its next denoiser call rather than at its end.
        from core.prior.gsi import Cancelled, _Ahead

        long = _Ahead(ahead._sample, 0, 4096)
        long.stop()
        assert isinstance(long._error, Cancelled)
    finally:
        env.close()


def test_a_process_exits_cleanly_while_a_refresh_is_sampled_ahead(walk_prior):
    """A helper thread still inside torch when the interpreter tears down can abort the process; the
    exit handler stops it first (within one denoiser call), so a script that never closes its buffer
    exits 0 with no sampling left running."""
    import subprocess
    import sys

    _, path = walk_prior
    code = (
        "import atexit, sys\n"
        "state = {}\n"
        # registered before core.prior.gsi's handler, so it runs after it (atexit runs last-in first)
        "atexit.register(lambda: print('stopped' if not state['ahead']._thread.is_alive() else 'still sampling'))\n"
        "from core.diffusion.checkpoint import load_prior\n"
        "from core.prior.gsi import GSIBuffer, _Ahead\n"
        "from core.sim.vec_env import VecEnv\n"
        "env = VecEnv(2, task='target_speed', seed=0, num_threads=1)\n"
        "buf = GSIBuffer(load_prior(sys.argv[1]), env.spec, env.model, size=4096, batch=256)\n"
        "state['ahead'] = _Ahead(buf._sample, 0, 4096)\n"  # what prefetch starts: a long one, under way at exit
        "assert state['ahead']._thread.is_alive()\n"
        "print('leaving')\n")
    done = subprocess.run([sys.executable, "-c", code, str(path)], cwd=Path(__file__).resolve().parent.parent,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.split() == ["leaving", "stopped"], (done.stdout, done.stderr[-2000:])
    assert "terminate called" not in done.stderr
