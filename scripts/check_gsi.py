"""GSI check on a trained prior: are generated start states standing, above the floor, and stable?
Run: python scripts/check_gsi.py [PRIOR]  (default runs/priors/walk_jog_run_cpu)
"""
import sys
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import numpy as np, torch, mujoco
torch.set_num_threads(1)
from core.character.humanoid import humanoid
from core.diffusion.checkpoint import load_prior
from core.prior.gsi import GSIBuffer, _lowest_point
from core.geom import quat
spec = humanoid()
prior = load_prior(sys.argv[1] if len(sys.argv) > 1 else "runs/priors/walk_jog_run_cpu")
model = mujoco.MjModel.from_xml_path(str(spec.mjcf_path))
buf = GSIBuffer(prior, spec, model, size=64, sampler="ddpm", batch=64, seed=0)
st = buf.states
up = quat.rotate(st.qpos[:, 3:7], np.broadcast_to([0, 0, 1.0], (64, 3)))[:, 2]
data = mujoco.MjData(model)
low = _lowest_point(model, data, st.qpos)
print(f"prior step {prior.meta['step']}: root height {st.qpos[:,2].min():.2f}..{st.qpos[:,2].max():.2f} m (median {np.median(st.qpos[:,2]):.2f}); "
      f"pelvis up-axis z median {np.median(up):.2f}, min {up.min():.2f}; lowest geom {low.min():+.3f} m")
ok = 0
for i in range(64):
    data.qpos[:] = st.qpos[i]; data.qvel[:] = st.qvel[i]; data.ctrl[:] = 0
    for _ in range(int(2 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    ok += np.isfinite(data.qpos).all()
print(f"2 s of physics finite from {ok}/64 GSI states")
