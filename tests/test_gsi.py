"""GSI: feature windows back to valid simulator states."""
import mujoco
import numpy as np

from core.character.humanoid import humanoid
from core.character.mujoco_pose import qpos_to_pose
from core.geom import quat
from core.motion.deepmimic import load_deepmimic
from core.motion.features import feature_layout, motion_windows, window_features
from core.prior.gsi import _lowest_point, windows_to_states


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
