"""Policy checkpoints: one safetensors file per save, a JSON header in its metadata, no pickle.

Tensors: ``net.*`` (actor, critic, observation normalizer, log-std), ``actor_opt.<i>.<key>``
and ``critic_opt.<i>.<key>`` (optimizer moments), ``rng.torch`` (the sampling generator) and
``reward.*`` (the reward model's tensors, if any) and ``rollout.*`` (where the envs were: their
simulator states, feature histories, goals and partial episode sums, so that a resumed run goes on
exactly). The header holds ``format`` =
"smp-policy", the iteration, sample count, resolved trainer config, optimizer param groups,
the reward model's JSON state (SMP running means), numpy RNG states, the recipe and its
content hash, and the best score so far. Files are written atomically (``core.files``).
"""
from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import save as st_save

from core.errors import DataError
from core.files import atomic_write_bytes, read_safetensors

FORMAT = "smp-policy"
FORMAT_VERSION = 1


def _optim_tensors(prefix: str, opt_state: dict, out: dict[str, torch.Tensor]) -> list:
    for pid, st in opt_state["state"].items():
        for k, v in st.items():
            if v is None:
                continue
            out[f"{prefix}.{pid}.{k}"] = torch.as_tensor(v).detach().cpu().clone().contiguous()
    return opt_state["param_groups"]


def _optim_state(prefix: str, groups: list, tensors: dict[str, torch.Tensor]) -> dict:
    state: dict[int, dict] = {}
    p = prefix + "."
    for k, v in tensors.items():
        if k.startswith(p):
            pid, key = k[len(p):].split(".", 1)
            state.setdefault(int(pid), {})[key] = v
    return {"state": state, "param_groups": groups}


def save_checkpoint(path: str | Path, ppo_state: dict, header: dict, rng_torch: torch.Tensor,
                    reward_tensors: dict[str, torch.Tensor] | None = None,
                    rollout_tensors: dict[str, torch.Tensor] | None = None) -> Path:
    """Write ``ppo_state`` (``PPO.state()``) and ``header`` (JSON-able) to ``path`` atomically."""
    tensors: dict[str, torch.Tensor] = {}
    for k, v in ppo_state["net"].items():
        tensors[f"net.{k}"] = v.detach().cpu().clone().contiguous()
    head = dict(header)
    head["actor_opt_groups"] = _optim_tensors("actor_opt", ppo_state["actor_opt"], tensors)
    head["critic_opt_groups"] = _optim_tensors("critic_opt", ppo_state["critic_opt"], tensors)
    tensors["rng.torch"] = rng_torch.detach().cpu().clone().contiguous()
    for k, v in (reward_tensors or {}).items():
        tensors[f"reward.{k}"] = v.detach().cpu().clone().contiguous()
    for k, v in (rollout_tensors or {}).items():
        tensors[f"rollout.{k}"] = v.detach().cpu().clone().contiguous()
    meta = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "header": json.dumps(head)}
    atomic_write_bytes(path, st_save(tensors, metadata=meta))
    return Path(path)


def load_checkpoint(path: str | Path) -> tuple[dict, dict, torch.Tensor, dict[str, torch.Tensor]]:
    """(header, ppo_state, rng_torch, reward_tensors) of a policy checkpoint; DataError names the file."""
    path = Path(path)
    tensors, meta = read_safetensors(path, "policy checkpoint")
    try:
        header = json.loads(meta["header"])
    except (KeyError, TypeError, ValueError, RecursionError) as exc:
        raise DataError(path, f"not a policy checkpoint (bad header: {exc})") from None
    if meta.get("format") != FORMAT:
        raise DataError(path, f"format is {meta.get('format')!r}, expected {FORMAT!r}")
    try:
        version = int(meta.get("format_version", "0"))
    except ValueError:
        raise DataError(path, f"bad format_version {meta.get('format_version')!r}") from None
    if version > FORMAT_VERSION:
        raise DataError(path, "checkpoint is from a newer SMP Studio; update it")
    try:
        net = {k[4:]: v for k, v in tensors.items() if k.startswith("net.")}
        ppo_state = {"net": net,
                     "actor_opt": _optim_state("actor_opt", header["actor_opt_groups"], tensors),
                     "critic_opt": _optim_state("critic_opt", header["critic_opt_groups"], tensors)}
        reward = {k[7:]: v for k, v in tensors.items() if k.startswith("reward.")}
        rng = tensors["rng.torch"]
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise DataError(path, f"the policy checkpoint is incomplete or damaged ({type(exc).__name__}: {exc})") from None
    return header, ppo_state, rng, reward


def load_branch_point(path: str | Path, iterations: int):
    """The checkpoint a branch starts from (``init_from``), as ``load_checkpoint`` gives it, for a run of
    ``iterations`` in all. DataError names a missing file or one that is no policy training checkpoint;
    ConfigError says when ``iterations`` (which count the parent's) end at or before its iteration."""
    from core.errors import ConfigError

    path = Path(path)
    if not path.is_file():
        raise DataError(path, "init_from names no file: give a policy checkpoint of another run (its "
                        "checkpoints/iter_*.safetensors or best.safetensors)")
    header, st, rng, tensors = load_checkpoint(path)
    missing = [k for k in ("config", "iteration", "samples", "obs_size", "act_size") if k not in header]
    if missing or not isinstance(header["config"], dict) or not isinstance(header["iteration"], int):
        raise DataError(path, f"init_from: the checkpoint's header lacks {missing or 'a readable config'}; give "
                        "a policy training checkpoint (a run's checkpoints/iter_*.safetensors or best.safetensors)")
    start = header["iteration"]
    if iterations <= start:
        raise ConfigError(f"{path}: init_from: the checkpoint is at iteration {start}, and the run's iterations "
                          f"({iterations}) end there: they count the parent's too, so set them past {start} "
                          f"(e.g. {start + 1000})")
    return header, st, rng, tensors


def load_policy(path: str | Path):
    """A ready ``ActorCritic`` (eval mode) and the checkpoint header, for evaluation and playback."""
    from core.rl.ppo import ActorCritic, PPOConfig

    from core.errors import SMPError

    header, st, _, _ = load_checkpoint(path)
    try:
        ppo_cfg = PPOConfig(**header["config"]["ppo"])
        obs_size, act_size = int(header["obs_size"]), int(header["act_size"])
        with torch.device("meta"):  # sizes from the header, checked against the weights before allocating
            shapes = {k: tuple(v.shape) for k, v in ActorCritic(obs_size, act_size, ppo_cfg).state_dict().items()}
    except (SMPError, KeyError, TypeError, ValueError, OverflowError, RuntimeError) as exc:
        raise DataError(path, f"bad network settings in the policy checkpoint ({type(exc).__name__}: {exc})") from None
    stored = {k: tuple(v.shape) for k, v in st["net"].items()}
    if shapes != stored:
        raise DataError(path, "the stored weights do not fit the network the checkpoint describes "
                              f"(obs_size {obs_size}, act_size {act_size})")
    bad = [k for k, v in st["net"].items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:  # else every action is NaN, and the error would name the env, not this file
        raise DataError(path, f"the policy holds non-finite values (NaN or inf) in {', '.join(bad[:3])}"
                              + (f" and {len(bad) - 3} more" if len(bad) > 3 else ""))
    with torch.random.fork_rng(devices=[]):  # first weights, overwritten next: not drawn from the caller's generator
        net = ActorCritic(obs_size, act_size, ppo_cfg)
    net.load_state_dict(st["net"])
    return net.eval(), header


def load_rollout_state(path: str | Path) -> dict[str, torch.Tensor]:
    """The ``rollout.*`` tensors of a training checkpoint (empty for checkpoints written before them)."""
    tensors, _ = read_safetensors(Path(path), "policy checkpoint")
    return {k[8:]: v for k, v in tensors.items() if k.startswith("rollout.")}
