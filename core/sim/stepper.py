"""Batched physics stepping of N copies of one model on a few CPU threads.

Why ``mujoco.rollout`` with a persistent pool: measured on this 2-core machine with the
humanoid (256 copies, 4 substeps at 1/120 s, one control step = one call):

  ThreadPoolExecutor over chunks of MjData calling mj_step   1 thread  7.4k ctrl steps/s
                                                             2 threads 4.6k (the bindings keep
                                                             the GIL in mj_step, threads contend)
  mujoco.rollout.Rollout (C++ thread pool, states in/out)    1 thread  7.3k
                                                             2 threads 12.7k

So the env keeps every copy's FULLPHYSICS state ([time, qpos, qvel]) in one numpy array and
hands it to ``Rollout.rollout`` each control step; contacts come back as contact-sensor
``sensordata`` (see ``core.sim.scene``). Each call starts the copies with a zero solver
warm start, so a copy's trajectory does not depend on which thread or MjData ran it: same
initial state and controls give bit-identical results for any thread count.
"""
from __future__ import annotations

import numpy as np

from core.errors import ConfigError


class BatchStepper:
    """Steps ``(N, state_size)`` states by ``substeps`` physics steps with held controls."""

    def __init__(self, model, num_threads: int = 2):
        import mujoco
        from mujoco import rollout

        if not isinstance(num_threads, (int, np.integer)) or num_threads < 1:
            raise ConfigError(f"num_threads must be a positive integer, got {num_threads!r}")
        self.model = model
        self.num_threads = int(num_threads)
        self._spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS.value)
        self.state_size = mujoco.mj_stateSize(model, self._spec)
        # nthread=0 runs on the calling thread (no pool overhead for one thread).
        self._rollout = rollout.Rollout(nthread=0 if self.num_threads == 1 else self.num_threads)
        self._datas = [mujoco.MjData(model) for _ in range(self.num_threads)]

    def step(self, states: np.ndarray, ctrl: np.ndarray, substeps: int) -> tuple[np.ndarray, np.ndarray]:
        """New states ``(N, S)`` and sensordata of every substep ``(N, substeps, nsensordata)``."""
        n = states.shape[0]
        control = np.ascontiguousarray(np.broadcast_to(ctrl[:, None, :], (n, substeps, ctrl.shape[-1])))
        chunk = max(1, n // (self.num_threads * 4))
        out, sens = self._rollout.rollout(self.model, self._datas, states, control, nstep=substeps,
                                          chunk_size=chunk)
        return out[:, -1], sens

    def close(self) -> None:
        self._rollout.close()

    def __del__(self):  # the pool owns C++ threads; stop them with the env
        try:
            self.close()
        except Exception:
            pass
