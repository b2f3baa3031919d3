"""A trained policy as an ONNX model, for engines and tools outside this project.

Raw observations in, two outputs:

- ``action``: the policy's mean action in its normalized space (about [-1, 1] per actuator). The
  mean, not a sample: the fixed exploration noise is a training device, and playback and the
  evaluation use the mean too.
- ``pd_target``: what the simulator's PD controllers are sent for it, ``mid + half * clip(action,
  -1, 1)`` per actuated joint, in radians (``VecEnv.targets``).

The graph holds the observation normalizer as it stood in the checkpoint (its mean, std and clip
frozen into constants) and the actor; not the critic. The model's metadata names the checkpoint,
its iteration, the task, the sizes, the action std and the actuators in output order.
"""
from __future__ import annotations

import contextlib
import io
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from core.errors import ConfigError, DataError
from core.files import SaveError

FORMAT = "smp-policy-onnx"
OPSET = 18


class ExportedPolicy(nn.Module):
    """normalize -> actor -> (mean action, PD targets), all float32."""

    def __init__(self, net, action_low: np.ndarray, action_high: np.ndarray):
        super().__init__()
        norm = net.obs_norm
        self.register_buffer("obs_mean", norm.mean.float().clone())
        self.register_buffer("obs_std", norm.var.sqrt().clamp_min(1e-4).float())  # as ObsNormalizer.forward
        self.clip = float(norm.clip)
        self.actor = net.actor
        low, high = (torch.as_tensor(v, dtype=torch.float32) for v in (action_low, action_high))
        self.register_buffer("target_mid", 0.5 * (low + high))
        self.register_buffer("target_span", 0.5 * (high - low))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = ((obs - self.obs_mean) / self.obs_std).clamp(-self.clip, self.clip)
        action = self.actor(x)
        return action, self.target_mid + self.target_span * action.clamp(-1.0, 1.0)


def export_onnx(run_dir: str | Path, out: str | Path, checkpoint: str = "best", quiet: bool = True) -> dict:
    """Write the run's policy at ``checkpoint`` ('best', 'latest' or a file) to ``out`` (.onnx),
    atomically; returns what it wrote (path, checkpoint, sizes). ``quiet`` hides the exporter's
    progress lines and warnings by changing process-wide settings for the duration: leave it off
    on a thread beside others (the studio), whose own warnings and prints it would swallow."""
    from core.files import atomic_write_bytes
    from core.jobs.run_dir import RunDir
    from core.rl.checkpoint import load_policy
    from core.rl.config import TrainerConfig
    from core.rl.evaluate import resolve_checkpoint
    from core.rl.trainer import build_env

    out = Path(out)
    if out.suffix.lower() != ".onnx":
        raise ConfigError(f"--onnx {out}: name the model file to write, ending in .onnx")
    if out.is_dir():
        raise SaveError(f"{out}: is a folder; name the model file to write (e.g. {out / 'policy.onnx'})")
    run = RunDir(run_dir)
    if not run.path.is_dir():
        raise DataError(run.path, "no such run folder")
    path = resolve_checkpoint(run, checkpoint)
    if not path.is_file():
        raise DataError(path, "no such checkpoint file")
    net, header = load_policy(path)
    cfg = TrainerConfig.from_dict(header["config"], str(path))
    env = build_env(cfg, num_envs=1)
    try:
        spec = env.spec
        if spec.num_actions != int(header["act_size"]) or env.obs_size != int(header["obs_size"]):
            raise DataError(path, f"the policy's sizes (obs {header['obs_size']}, actions {header['act_size']}) do "
                                  f"not fit its task's env (obs {env.obs_size}, actions {spec.num_actions})")
        actuators = [env.model.actuator(i).name for i in range(env.model.nu)][:spec.num_actions]
        model = ExportedPolicy(net, spec.action_low, spec.action_high).eval()
    finally:
        env.close()
    example = torch.zeros(2, int(header["obs_size"]))
    try:
        with _quiet_exporter() if quiet else contextlib.nullcontext():
            program = torch.onnx.export(model, (example,), None, input_names=["obs"],
                                        output_names=["action", "pd_target"],
                                        dynamic_shapes={"obs": {0: torch.export.Dim("batch")}}, dynamo=True,
                                        opset_version=OPSET, verbose=False)
    except ImportError as exc:  # torch's exporter needs onnx and onnxscript, which the studio does not
        raise ConfigError(f"export --onnx needs the packages onnx and onnxscript ({exc}); install them with "
                          "pip install -e '.[interop]'") from None
    except Exception as exc:  # the exporter's own failures (a version of onnxscript it does not expect, ...)
        raise DataError(path, f"torch's ONNX exporter failed on this policy ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    meta = {
        "format": FORMAT,
        "checkpoint": str(path),
        "iteration": str(int(header.get("iteration", 0))),
        "task": cfg.task,
        "obs_size": str(int(header["obs_size"])),
        "act_size": str(int(header["act_size"])),
        "action_std": repr(float(cfg.ppo.action_std)),
        "actuators": json.dumps(actuators),
    }
    program.model.metadata_props.update({f"smp.{k}": v for k, v in meta.items()})
    buf = io.BytesIO()
    with _quiet_exporter() if quiet else contextlib.nullcontext():
        program.save(buf)
    atomic_write_bytes(out, buf.getvalue())  # makes the folder, or a SaveError naming it
    return {"onnx": str(out), "checkpoint": str(path), "iteration": int(header.get("iteration", 0)),
            "obs_size": int(header["obs_size"]), "act_size": int(header["act_size"]),
            "outputs": ["action", "pd_target"]}


@contextlib.contextmanager
def _quiet_exporter():
    """The exporter's progress lines and notes on optional packages (torchvision) are not the user's
    concern; its errors still raise."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)
