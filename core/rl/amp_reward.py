"""AMP and AMP-frozen as trainer reward modes: ``reward = "amp"`` and ``reward = "amp_frozen"``.

Architecture: two builders registered with ``core.rl.rewards`` wrap ``core.prior.amp.AMPReward``
in the trainer's ``RewardModel`` protocol. "amp" reads the experiment's ``motion_dataset``
(every feature window of every clip, sampled by clip weight) and trains the discriminator
after each PPO update. "amp_frozen" reuses the discriminator of an earlier AMP run, named
by ``discriminator`` (an AMP run folder, one of its checkpoints, or a discriminator file
written by ``AMPReward.save``) and never updates it; it reads no dataset. The model's whole
state (weights, input normalizer, optimizer moments, replay, RNG) goes into the policy
checkpoint as ``reward.disc.*`` / ``reward.opt.*`` / ``reward.replay`` / ``reward.rng``
tensors plus a JSON header entry, so a resumed run continues from exactly where it was.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from core.errors import ConfigError, DataError
from core.rl.rewards import RewardModel, register_reward

class AMPRewardModel:
    """The trainer's view of an ``AMPReward``: scores rollouts, trains after the update, saves its state."""

    def __init__(self, amp, minibatch: int, source: str = ""):
        self.amp = amp
        self.minibatch = int(minibatch)
        self.source = source  # where a frozen discriminator came from (logged in the header)
        self.name = "amp_frozen" if amp.frozen else "amp"

    def rewards(self, windows):
        out = self.amp(windows)
        ok = np.isfinite(out.logits)  # NaN logit: a blown-up window, rewarded 0
        stats = {"amp_reward_mean": float(out.rewards.mean()), "amp_reward_std": float(out.rewards.std()),
                 "amp_logit_agent": float(out.logits[ok].mean()) if ok.any() else None,
                 # How often D calls the policy's motion fake: with a frozen D the paper sees this drop
                 # as the policy learns to exploit it.
                 "amp_agent_detected": float((out.logits[ok] < 0).mean()) if ok.any() else None}
        return out.rewards, stats

    def after_update(self, windows):
        return self.amp.update(windows, minibatch=self.minibatch)

    def state(self):
        from core.rl.checkpoint import _optim_tensors

        st = self.amp.state_dict()
        tensors = {f"disc.{k}": v for k, v in st["disc"].items()}
        groups = _optim_tensors("opt", st["opt"], tensors)
        tensors["replay"] = st["replay"]
        tensors["rng"] = st["rng"]
        meta = {"amp": {"describe": st["describe"], "frozen": st["frozen"], "replay_count": st["replay_count"],
                        "updates": st["updates"], "opt_groups": groups, "source": self.source}}
        return meta, tensors

    def load_state(self, meta, tensors):
        from core.rl.checkpoint import _optim_state

        try:
            m = meta["amp"]
            st = {"describe": m["describe"], "frozen": m["frozen"], "replay_count": m["replay_count"],
                  "updates": m["updates"], "opt": _optim_state("opt", m["opt_groups"], tensors),
                  "disc": {k[5:]: v for k, v in tensors.items() if k.startswith("disc.")},
                  "replay": tensors["replay"], "rng": tensors["rng"]}
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise DataError(None, f"the checkpoint holds no usable AMP state ({type(exc).__name__}: {exc}); "
                                  "was it written by a run with another reward?") from None
        if bool(st["frozen"]) != self.amp.frozen:
            raise DataError(None, "the checkpoint's discriminator was "
                                  f"{'frozen' if st['frozen'] else 'training'}, this run's is not")
        self.amp.load_state_dict(st, source="<checkpoint reward state>")


# ==========================================================================================
def demo_windows(dataset: str, spec, frame: str = "heading") -> tuple[np.ndarray, np.ndarray]:
    """Every feature window of a dataset's clips (in the feature ``frame``) and a sampling weight for
    each (clip weight / its windows)."""
    from core.motion.library import load_library

    lib = load_library(dataset, spec)
    x, clip, _ = lib.windows(frame=frame)
    bad = ~np.isfinite(x).all(axis=(1, 2))
    if bad.any():
        c = lib.clips[int(clip[bad.argmax()])]
        raise DataError(c.source or dataset, f"{int(bad.sum())} feature window(s) contain NaN or infinity "
                                             "(broken frames in the clip?)")
    per_clip = np.bincount(clip, minlength=len(lib.clips))
    return x, lib.weights[clip] / per_clip[clip]


def read_discriminator(path: str | Path, layout, seed: int):
    """A frozen ``AMPReward`` from an AMP run folder, a policy checkpoint of one, or a discriminator file."""
    from core.files import read_safetensors
    from core.jobs.run_dir import RunDir
    from core.prior.amp import FILE_FORMAT, AMPReward
    from core.rl.checkpoint import FORMAT as POLICY_FORMAT
    from core.rl.checkpoint import load_checkpoint

    path = Path(path)
    if path.is_dir():  # a run folder: the discriminator as it was at the end of that training
        latest = RunDir(path).latest_checkpoint()
        if latest is None:
            raise DataError(path, "the folder holds no training checkpoint; train the AMP run first "
                                  "(reward = 'amp'), then point 'discriminator' at its folder")
        path = latest
    elif not path.exists():
        raise DataError(path, "discriminator not found; 'discriminator' must name an AMP run folder, one of its "
                              "checkpoints, or a discriminator .safetensors file (train with reward = 'amp' first)")
    _, meta = read_safetensors(path, "AMP discriminator or policy checkpoint")
    fmt = meta.get("format")
    if fmt == FILE_FORMAT:
        return AMPReward.from_file(path, layout, seed)
    if fmt != POLICY_FORMAT:
        raise DataError(path, f"format {fmt!r} is neither an AMP discriminator ({FILE_FORMAT!r}) nor a policy "
                              f"checkpoint ({POLICY_FORMAT!r})")
    header, _, _, tensors = load_checkpoint(path)
    reward = (header.get("config") or {}).get("reward") if isinstance(header.get("config"), dict) else None
    if reward not in ("amp", "amp_frozen"):
        raise DataError(path, f"a checkpoint of a reward = {reward!r} run holds no discriminator; "
                              "point 'discriminator' at a run trained with reward = 'amp'")
    try:
        describe = header["reward_state"]["amp"]["describe"]
    except (KeyError, TypeError):
        raise DataError(path, "the checkpoint lacks its AMP state ('reward_state.amp.describe')") from None
    disc = {k[5:]: v for k, v in tensors.items() if k.startswith("disc.")}
    return AMPReward.from_record(disc, describe, path, layout, seed)


def _minibatch(cfg) -> int:
    return cfg.amp.minibatch or 2 * cfg.num_envs  # reference: 2 x num_envs


@register_reward("amp")
def _build_amp(cfg, env) -> RewardModel:
    from core.prior.amp import AMPReward

    if not cfg.motion_dataset:
        raise ConfigError("reward 'amp' trains its discriminator against mocap: set motion_dataset (a dataset TOML)")
    x, w = demo_windows(cfg.motion_dataset, env.spec, env.feature_layout.frame)
    amp = AMPReward(env.feature_layout, cfg.amp, demo_windows=x, demo_weights=w, seed=cfg.seed + 104729)
    return AMPRewardModel(amp, _minibatch(cfg))


@register_reward("amp_frozen")
def _build_amp_frozen(cfg, env) -> RewardModel:
    if not cfg.discriminator:
        raise ConfigError("reward 'amp_frozen' reuses a trained discriminator: set discriminator to an AMP run "
                          "folder, one of its checkpoints, or a discriminator .safetensors file")
    amp = read_discriminator(cfg.discriminator, env.feature_layout, seed=cfg.seed + 104729)
    return AMPRewardModel(amp, _minibatch(cfg), source=str(cfg.discriminator))

