"""The trainer's config: one dataclass with a docstring per field, loaded from TOML.

Unknown keys are refused with a ConfigError naming the key (top level, ``[ppo]`` and ``[amp]``), so a
typo never silently trains with a default. Path rules: ``recipe`` and ``motion_dataset``
are relative to the TOML file (they point into resources/); ``prior`` and ``out`` are
relative to the working directory (they point at run products, as the prior configs'
``out`` does), and so is ``discriminator``.
"""
from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from core.errors import ConfigError
from core.files import read_toml
from core.prior.amp import AMPConfig
from core.rl.ppo import PPOConfig
from core.values import is_finite_number, is_int

# Settings a resumed run may change: how long it goes and how it is kept, update_threads (the order of the
# update's float sums, nothing the run's rules depend on), and out (a run folder moved or copied resumes
# where it is now: its checkpoints are read from there).
RESUME_SAFE = ("iterations", "checkpoint_every", "keep_checkpoints", "max_rollbacks", "name", "description",
               "update_threads", "out")
MAX_SUBSTEPS = 64  # 10 x 1/300 s is the finest anyone runs; a million would never finish an iteration


@dataclass
class TrainerConfig:
    """Everything one training run needs; the resolved copy goes into the run's spec.json."""

    out: str = "runs/train/default"
    """Run folder (metrics, events, checkpoints). Rerunning with the same folder resumes."""
    name: str = ""
    """Display name."""
    description: str = ""
    """Free text."""
    task: str = "target_speed"
    """Task name (core.tasks registry): imitation, target_speed, steering, location, dodgeball, getup, carry."""
    task_config: dict = field(default_factory=dict)
    """Task settings (the task's own keys; unknown ones are refused by the task)."""
    reward: str = "smp"
    """Prior reward: "smp", "none" (task reward only), or a registered model ("amp", "amp_frozen")."""
    prior: str = ""
    """Prior checkpoint (file or folder holding prior.safetensors) for reward "smp"."""
    discriminator: str = ""
    """For reward "amp_frozen": the discriminator to reuse without updates: an AMP run folder (its newest
    checkpoint), one of its checkpoints, or a discriminator .safetensors file."""
    init_from: str = ""
    """A policy checkpoint of another run (its ``checkpoints/iter_*.safetensors`` or ``best.safetensors``) that
    this run starts from, when its own folder holds no checkpoint yet: a branch or a fine-tuning (the same run
    at a lower learning rate, under other reward weights or task settings). Its networks, optimizer states and
    observation normalizer are taken, the reward's running normalizer too when the reward and its prior are the
    same, and its iteration and sample counts carry on; this config's learning rates and action std apply. The
    network and observation sizes must match. The parent's metrics rows up to that iteration are copied into
    this run's metrics.jsonl, so its curves, samples and CPU hours count the training it inherits. Read only at
    the first start: a resume goes on from this run's own checkpoints."""
    recipe: str = ""
    """Recipe JSON (composition of styles/masks); its prior is used when ``prior`` is empty."""
    style: str = ""
    """Style label of a conditional prior ("" = unconditional); not with a recipe, which names its own."""
    cfg_weight: float = 1.0
    """Classifier-free guidance weight for ``style``."""
    prior_weight: float | None = None
    """w_prior in r = w_prior r_prior + w_task r_task; default 0.5 with a task, 1 for imitation, 0 without a prior."""
    task_weight: float | None = None
    """w_task; default 0.5 with a prior, 1 without one, 0 for imitation."""
    sds_loss_scale: float = 6.0
    """w_s in r_smp = exp(-w_s mean_K L~_t)."""
    diffusion_steps: list[int] = field(default_factory=list)
    """Ensemble timesteps K; empty = {0.44N, 0.30N, 0.16N} = {22, 15, 8} for N = 50."""
    global_obs: bool = False
    """Policy observations and prior windows in world axes, not the heading frame (the reference's
    single-clip imitation setting); the prior must then be trained with ``frame = "world"``."""
    random_single_timestep: bool = False
    """Ablation: one timestep per window, uniform in [min K, max K], instead of the ensemble."""
    reward_bf16: bool = False
    """Run the denoiser under bf16 autocast for the reward (about 2x faster on AMX CPUs)."""
    reward_normalizer_samples: float = 1e8
    """The SMP running means stop updating after this many windows."""
    reward_chunk: int = 256
    """Windows per denoiser call when scoring a rollout (256: 1.5-1.8x faster than 4096 on CPU, cache-bound)."""
    overlap_reward: bool = True
    """Score each slice of the rollout's prior windows on a worker thread as soon as its steps are
    simulated, so the denoiser runs while MuJoCo steps on (SMP only; the normalization and rewards
    still happen once per rollout, in order). False: one call after the rollout, as the reference."""
    num_envs: int = 64
    """Parallel simulated characters."""
    rollout_steps: int = 32
    """Control steps per env per iteration (samples per iteration = num_envs x rollout_steps)."""
    iterations: int = 100
    """Total PPO iterations; a resumed run continues up to this."""
    seed: int = 0
    """Seed of the env, the action noise and the reward noise."""
    threads: int = 2
    """MuJoCo stepping threads."""
    torch_threads: int = 1
    """torch CPU threads. 1 by default: on a 2-core box shared with MuJoCo's pool (or other jobs), 2 torch
    threads made the PPO update 2-30x slower (thread barriers stall when a core is busy; bench/bench_train.py)."""
    update_threads: int = 0
    """torch CPU threads for the PPO update alone; 0: ``torch_threads``. The sim's threads wait while the
    networks update, so on a machine this run has to itself the update can use them: 2 cut it from
    0.27 to 0.19 s on 2 cores (networks [512, 256], 2048 samples). With other busy processes (several
    queue jobs) keep 0: torch's thread barriers stall on a busy core. Not the AMP discriminator's
    update: torch's extra threads do not flush denormals (core/torch_cpu.py), and its weight decay
    makes them; the PPO networks train without decay."""
    substeps: int = 4
    """Physics substeps per 30 Hz control step (4 x 1/120 s or 10 x 1/300 s)."""
    episode_seconds: float | None = None
    """Episode length; default the task's (10 s imitation/getup, 20 s tasks)."""
    state_init: str = "default"
    """Initial states: "default" (rest pose), "reference" (RSI from motion_dataset) or "gsi" (sampled from the prior)."""
    motion_dataset: str = ""
    """Dataset TOML of reference clips: RSI for state_init = "reference", and the DTW reference in evaluation."""
    gsi_size: int = 1024
    """GSI buffer size (reference 4096; generation costs CPU time)."""
    gsi_every: int = 50
    """Refresh a quarter of the GSI buffer every this many iterations (reference 50)."""
    gsi_prefetch: bool = True
    """Sample each refresh ahead on a low-priority thread, in the time the PPO update leaves a core
    idle (the same states, in the same slots, at the same iteration as without)."""
    checkpoint_every: int = 10
    """Save a checkpoint every this many iterations (and always at the end or on stop)."""
    keep_checkpoints: int = 3
    """Periodic checkpoints kept (plus best.safetensors, and every one an evaluation in evals.jsonl names)."""
    max_rollbacks: int = 5
    """Consecutive non-finite updates tolerated (each rolled back) before the run fails."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO hyperparameters ([ppo] table)."""
    amp: AMPConfig = field(default_factory=AMPConfig)
    """Discriminator settings for reward "amp" ([amp] table); "amp_frozen" takes its network from the file."""

    def __post_init__(self) -> None:
        if isinstance(self.ppo, dict):
            self.ppo = ppo_from_dict(self.ppo)
        if not isinstance(self.ppo, PPOConfig):
            raise ConfigError(f"ppo must be a table of PPO settings, got {self.ppo!r}")
        self.amp = amp_from_dict(self.amp)
        for k in ("out", "name", "description", "task", "reward", "prior", "recipe", "style", "state_init",
                  "motion_dataset", "discriminator", "init_from"):
            if not isinstance(getattr(self, k), str):
                raise ConfigError(f"{k} must be a string, got {getattr(self, k)!r}")
        for k in ("global_obs", "random_single_timestep", "reward_bf16", "overlap_reward", "gsi_prefetch"):
            if not isinstance(getattr(self, k), bool):
                raise ConfigError(f"{k} must be true or false, got {getattr(self, k)!r}")
        for k in ("seed", "max_rollbacks", "update_threads"):
            v = getattr(self, k)
            if not is_int(v) or v < 0:
                raise ConfigError(f"{k} must be an integer >= 0, got {v!r}")
        for k, v in (("episode_seconds", self.episode_seconds),
                     ("reward_normalizer_samples", self.reward_normalizer_samples)):
            if v is not None and (not is_finite_number(v)
                                  or v <= 0):
                raise ConfigError(f"{k} must be a positive number, got {v!r}")
        if not isinstance(self.diffusion_steps, (list, tuple)) or not all(
                isinstance(t, int) and not isinstance(t, bool) and t >= 0 for t in self.diffusion_steps):
            raise ConfigError(f"diffusion_steps must be a list of integers >= 0, got {self.diffusion_steps!r}")
        for k in ("num_envs", "rollout_steps", "iterations", "checkpoint_every", "keep_checkpoints",
                  "threads", "torch_threads", "substeps", "reward_chunk", "gsi_size", "gsi_every"):
            v = getattr(self, k)
            if not is_int(v) or v < 1:
                raise ConfigError(f"{k} must be a positive integer, got {v!r}")
        if not self.out.strip():
            raise ConfigError("out must name the run's folder (e.g. runs/train/my_run), got an empty string")
        if self.substeps > MAX_SUBSTEPS:
            raise ConfigError(f"substeps must be at most {MAX_SUBSTEPS} physics steps per control step, "
                              f"got {self.substeps}")
        if self.state_init not in ("default", "reference", "gsi"):
            raise ConfigError(f"state_init must be 'default', 'reference' or 'gsi', got {self.state_init!r}")
        if self.state_init == "reference" and not self.motion_dataset:
            raise ConfigError("state_init = 'reference' needs motion_dataset (a dataset TOML)")
        if self.state_init == "gsi" and self.reward != "smp":
            raise ConfigError("state_init = 'gsi' samples from the SMP prior; it needs reward = 'smp'")
        has_prior = self.reward != "none"
        imitation = self.task == "imitation"
        if self.prior_weight is None:
            self.prior_weight = 0.0 if not has_prior else (1.0 if imitation else 0.5)
        if self.task_weight is None:
            self.task_weight = 0.0 if imitation and has_prior else (0.5 if has_prior else 1.0)
        for k in ("prior_weight", "task_weight", "sds_loss_scale", "cfg_weight"):
            v = getattr(self, k)
            if not is_finite_number(v) or v < 0:
                raise ConfigError(f"{k} must be a finite number >= 0, got {v!r}")
        from core.prior.recipe import CFG_RANGE

        if self.cfg_weight > CFG_RANGE[1]:  # the range a recipe allows: a weight beyond it samples noise
            raise ConfigError(f"cfg_weight must be in [{CFG_RANGE[0]:g}, {CFG_RANGE[1]:g}], got {self.cfg_weight}")
        self.diffusion_steps = [int(t) for t in self.diffusion_steps]
        if not isinstance(self.task_config, dict):
            raise ConfigError(f"task_config must be a table, got {self.task_config!r}")
        from core.tasks import make_task

        make_task(self.task, **self.task_config)  # the task's own checks, before any env is built

    def check_new_run(self) -> None:
        """Refuse (ConfigError) settings a run would silently ignore, for a run about to be started or
        queued (``load_trainer_config``, ``core.jobs.worker.check_job``). Not in ``__post_init__``: runs made
        before these checks saved such configs in their checkpoints, and must still play, evaluate and resume."""
        if self.recipe and self.style:
            raise ConfigError(f"style ({self.style!r}) and recipe ({self.recipe!r}) are both set, but a recipe names "
                              "its own styles and the trainer would ignore style: give one or the other (a sweep "
                              "over styles takes a prior, not a recipe)")
        if self.style and self.reward != "smp":
            raise ConfigError(f"style ({self.style!r}) conditions the SMP prior, but reward is {self.reward!r}: set "
                              "reward = 'smp' and a prior, or leave style out")

    @property
    def samples_per_iteration(self) -> int:
        return self.num_envs * self.rollout_steps

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["ppo"] = self.ppo.to_dict()
        d["amp"] = self.amp.to_dict()
        d["task_config"] = dict(self.task_config)
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "<config>") -> "TrainerConfig":
        if not isinstance(d, dict):
            raise ConfigError(f"{source}: a trainer config must be a table")
        known = {f.name for f in fields(cls)}
        for k in d:
            if k not in known:
                raise ConfigError(f"{source}: unknown key {k!r}; known keys: {', '.join(sorted(known))}")
        d = dict(d)
        try:
            if "ppo" in d:
                d["ppo"] = ppo_from_dict(d["ppo"], source)
            if "amp" in d:
                d["amp"] = amp_from_dict(d["amp"], source)
            return cls(**d)
        except ConfigError as exc:
            if str(exc).startswith(f"{source}:"):
                raise
            raise ConfigError(f"{source}: {exc}") from None


def table_from_dict(cls, d, source: str, table: str, what: str):
    """A settings dataclass (``[ppo]``, ``[amp]``) from its TOML table, refusing unknown keys by name."""
    if isinstance(d, cls):
        return d
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: {table} must be a table of {what}, got {d!r}")
    known = {f.name for f in dataclasses.fields(cls)}
    for k in d:
        if k not in known:
            raise ConfigError(f"{source}: unknown key '{table}.{k}'; known [{table}] keys: {', '.join(sorted(known))}")
    return cls(**d)


def ppo_from_dict(d: dict, source: str = "<config>") -> PPOConfig:
    return table_from_dict(PPOConfig, d, source, "ppo", "PPO settings")


def amp_from_dict(d: dict, source: str = "<config>") -> AMPConfig:
    return table_from_dict(AMPConfig, d, source, "amp", "discriminator settings")


def _set_dotted(doc: dict, key: str, value) -> None:
    parts = key.split(".")
    cur = doc
    for i, p in enumerate(parts[:-1]):
        cur = cur.setdefault(p, {})
        if not isinstance(cur, dict):  # task.x=1 where task is a name, not a table
            raise ConfigError(f"override {key}: {'.'.join(parts[:i + 1])} is {cur!r}, not a table of settings")
    cur[parts[-1]] = value


def parse_override(text: str) -> tuple[str, object]:
    """``key=value`` with the value read as TOML (numbers, booleans, strings, lists); bare words are strings."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like key=value (e.g. iterations=200 or ppo.actor_lr=3e-4)")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value


def read_trainer_doc(path: str | Path) -> dict:
    """A trainer config TOML as its table, with the paths that are relative to the file made absolute;
    not yet checked (``TrainerConfig.from_dict`` does that)."""
    path = Path(path)
    doc = read_toml(path, "trainer config")
    for k in ("recipe", "motion_dataset"):
        if doc.get(k) and isinstance(doc[k], str) and not Path(doc[k]).is_absolute():
            doc[k] = str((path.parent / doc[k]).resolve())
    return doc


def load_trainer_config(path: str | Path | None = None, overrides: dict | list[str] | None = None) -> TrainerConfig:
    """A TrainerConfig from a TOML file (or defaults) plus overrides (dotted keys allowed)."""
    doc: dict = {}
    source = "<overrides>"
    if path is not None:
        source = str(path)
        doc = read_trainer_doc(path)
    items = overrides.items() if isinstance(overrides, dict) else (parse_override(o) for o in overrides or [])
    for k, v in items:
        _set_dotted(doc, k, v)
    cfg = TrainerConfig.from_dict(doc, source)
    try:
        cfg.check_new_run()
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return cfg
