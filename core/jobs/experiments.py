"""An experiment config (``resources/experiments/*.toml``, what ``main.py train --config`` takes) as a job.

The queue's own job fields (task, prior, weights, envs, iterations, seed, ...) are only part of
what an experiment sets: the PPO settings measured for this machine (networks, action std,
actor rate), the task's settings, the initial-state rule and so on live in the rest of the file.
``spec_from_experiment`` maps the file's keys onto the job's fields and carries the rest in
``JobSpec.extra``, so the queued job trains what ``main.py train --config`` would, with only the
run folder chosen by the queue. The job holds a copy of the settings, not the path: editing the
file later does not change a job already queued, and the queue file alone says what a job ran.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from core.jobs.queue import OWN_TRAINER_KEYS, JobSpec
from core.paths import PROJECT_ROOT, RESOURCES
from core.rl.config import TrainerConfig, read_trainer_doc

EXPERIMENTS = RESOURCES / "experiments"
# The trainer keys the queue decides itself: where the run goes.
QUEUE_DECIDES = ("out",)
# Trainer key -> JobSpec field, for the keys a job sets from its own fields.
FIELD_OF = {"name": "title", "task": "task", "prior": "prior", "recipe": "recipe", "style": "style",
            "prior_weight": "w_prior", "task_weight": "w_task", "num_envs": "num_envs",
            "iterations": "iterations", "seed": "seed", "torch_threads": "torch_threads"}
KEY_OF = {field_name: key for key, field_name in FIELD_OF.items()}
# Paths a config resolves against its own folder: kept relative to the project when inside it, as the
# worker runs in the project folder, so a job also runs on a Ray node whose checkout lives elsewhere.
FILE_RELATIVE = ("recipe", "motion_dataset")


def list_experiments(folder: str | Path = EXPERIMENTS) -> list[Path]:
    """The experiment TOMLs in ``folder``, by name."""
    folder = Path(folder)
    return sorted(folder.glob("*.toml")) if folder.is_dir() else []


def spec_from_experiment(path: str | Path, **fields) -> JobSpec:
    """The job that trains experiment ``path``; ``fields`` set JobSpec fields on top (seed, runner, ...).

    Fields the file also sets replace its keys before the defaults that depend on others are worked
    out, as ``main.py train --config X key=value`` does: another task gets that task's default
    weights unless the file sets them. The result is checked as ``main.py train`` checks it
    (ConfigError naming the file and the key)."""
    path = Path(path)
    doc = read_trainer_doc(path)
    for k in FILE_RELATIVE:  # a value of another type is left for TrainerConfig to refuse, file and key named
        if doc.get(k) and isinstance(doc[k], str) and Path(doc[k]).is_relative_to(PROJECT_ROOT):
            doc[k] = str(Path(doc[k]).relative_to(PROJECT_ROOT))
    doc.update({KEY_OF[f]: v for f, v in fields.items() if f in KEY_OF})
    cfg = TrainerConfig.from_dict(dict(doc), str(path))  # refuses unknown keys and bad values by name
    own = {field_name: getattr(cfg, key) for key, field_name in FIELD_OF.items()}
    own["title"] = own["title"] or path.stem
    extra = {k: v for k, v in doc.items() if k not in OWN_TRAINER_KEYS}
    if "reward" not in extra:  # the job would otherwise decide it from whether a prior is named
        extra["reward"] = cfg.reward
    return replace(JobSpec(**own, extra=extra), **{f: v for f, v in fields.items() if f not in KEY_OF})


def describe_settings(extra: dict, description_chars: int = 240) -> str:
    """What a job's ``extra`` sets, as text: its description (cut short), then a line per setting,
    a table's keys dotted (``ppo.actor_lr = 3e-05``)."""
    flat: list[str] = []
    for key, value in extra.items():
        if key == "description":
            continue
        if isinstance(value, dict):
            flat += [f"{key}.{k} = {v}" for k, v in value.items()]
        else:
            flat.append(f"{key} = {value}")
    text = str(extra.get("description", "")).strip()
    if len(text) > description_chars:
        text = text[:description_chars].rsplit(" ", 1)[0] + " ..."
    settings = "Also sets:\n" + "\n".join(f"  {line}" for line in flat) if flat else ""
    return "\n\n".join(t for t in (text, settings) if t)


BRANCH_ITERATIONS = 1000  # how far a branch trains past its checkpoint unless told


def _changed(value, default):
    """``value`` where it differs from ``default``; a table, only its keys that differ (None: nothing)."""
    if isinstance(value, dict) and isinstance(default, dict):
        d = {k: v for k, v in value.items() if k not in default or v != default[k]}
        return d or None
    return None if value == default else value


def spec_from_checkpoint(path: str | Path, iterations: int | None = None, **fields) -> JobSpec:
    """A job that branches from a policy checkpoint (``init_from``): the checkpoint's run's settings, as
    its header saved them, and ``iterations`` past its iteration (BRANCH_ITERATIONS unless given). The
    job's extra holds only the settings that differ from the trainer's defaults, so the dialog lists
    what the run chose; the queue picks the run folder. DataError names a file that is no policy
    checkpoint; ``fields`` set JobSpec fields on top."""
    from core.errors import DataError
    from core.paths import for_the_worker
    from core.rl.checkpoint import load_checkpoint

    path = Path(path)
    header = load_checkpoint(path)[0]
    if not isinstance(header.get("config"), dict) or not isinstance(header.get("iteration"), int):
        raise DataError(path, "the checkpoint's header has no training config and iteration to branch from")
    run = path.parent.parent.name if path.parent.name == "checkpoints" else path.stem
    cfg = TrainerConfig.from_dict(header["config"], str(path)).to_dict()
    defaults = TrainerConfig().to_dict()
    extra = {}
    for k, v in cfg.items():
        if k in OWN_TRAINER_KEYS or k in ("description", "init_from"):
            continue
        kept = _changed(v, defaults.get(k))
        if kept is not None:
            extra[k] = kept
    extra["reward"] = cfg["reward"]  # decided by the run, not by whether the job names a prior
    extra["init_from"] = for_the_worker(str(path.resolve()))
    extra["description"] = f"A branch of {run} at its iteration {header['iteration']} ({path.name})"
    own = {field_name: cfg[key] for key, field_name in FIELD_OF.items()}
    own["title"] = f"{run}_from_{header['iteration']}"
    own["iterations"] = header["iteration"] + (BRANCH_ITERATIONS if iterations is None else int(iterations))
    return replace(JobSpec(**own, extra=extra), **fields)
