"""A training worker: ``python -m core.jobs.worker [--nice N] RUN_DIR`` trains one job and exits.

Architecture: the runner writes ``RUN_DIR/job.json`` (a ``JobSpec``) and starts this module in
a fresh interpreter (spawned, never forked from the GUI). The worker sets torch's thread count
explicitly, resolves the job's entry (``core.rl.trainer:train`` by default), turns the spec into
the trainer's config and calls ``train(config, callback)``. Everything it reports goes to the
run folder (``core.jobs.run_dir``): the trainer writes metrics, checkpoints and events; the
worker adds a ``failed`` event when the entry cannot be imported or raises, so a watcher always
learns why a run ended. SIGTERM asks for a clean stop: the callback returns False at the next
iteration and the trainer saves and returns. ``--nice N`` lowers the worker's CPU priority by N
first thing (the studio's local runner passes ``WORKER_NICE``), so on a machine with few cores the
studio's GUI and render threads get the cores when they want them and training takes the rest.

Exit codes: 0 finished (or stopped on request), 2 bad job file, 3 entry not importable,
4 the trainer raised.
"""
from __future__ import annotations

import importlib
import inspect
import json
import os
import signal
import sys
import traceback
from pathlib import Path

from core.jobs.queue import DEFAULT_ENTRY, JobSpec
from core.jobs.run_dir import RunDir

JOB_FILE = "job.json"
WORKER_NICE = 10
"""How much lower than the studio its local workers run by default (``os.nice``); 0: the same priority."""
_stop_requested = False


def _request_stop(signum, frame) -> None:  # noqa: ARG001
    global _stop_requested
    _stop_requested = True


def should_continue(*_args, **_kwargs) -> bool:
    """The trainer's callback: False once a stop was requested (SIGTERM)."""
    return not _stop_requested


def trainer_config(spec: JobSpec, run_dir: Path) -> dict:
    """The trainer config keys (``core.rl.config.TrainerConfig``) of a job; ``extra`` overrides the rest."""
    # The prior's reward: the one extra names (an experiment's, or AMP), kept as given as `train --config`
    # keeps it (GSI needs the SMP prior even at weight 0); else SMP when the job names a recipe or a
    # prior and weights it, and none otherwise.
    named = spec.extra.get("reward")
    reward = named or ("smp" if (spec.recipe or spec.prior) and spec.w_prior > 0 else "none")
    cfg = {"out": str(run_dir), "name": spec.label(), "task": spec.task, "reward": reward,
           "prior": spec.prior, "recipe": spec.recipe, "style": spec.style,
           "prior_weight": float(spec.w_prior) if reward != "none" else 0.0, "task_weight": float(spec.w_task),
           "num_envs": spec.num_envs, "iterations": spec.iterations, "seed": spec.seed,
           "torch_threads": spec.torch_threads, "threads": 2}
    cfg.update({k: v for k, v in spec.extra.items() if k != "reward"})  # the reward is decided above
    return cfg


def check_job(spec: JobSpec, styles: list[str] | None = None) -> None:
    """Refuse at queueing what the worker would refuse at start, for a job with the default entry: its
    trainer config, checked as the trainer checks it (ConfigError naming the key and the job), and what
    the config's prior reward reads (``core.rl.rewards.check_prior_inputs``: the prior or recipe file,
    its character, its styles), and the checkpoint a branch starts from (``init_from``). ``styles``: the
    styles a sweep gives the job, each checked in its place."""
    if spec.entry != DEFAULT_ENTRY:
        return
    from dataclasses import replace

    from core.errors import ConfigError
    from core.rl.config import TrainerConfig
    from core.rl.rewards import check_prior_inputs

    cfg = None
    for st in (styles or [spec.style]):
        one = replace(spec, style=st)
        cfg = TrainerConfig.from_dict(trainer_config(one, Path("runs/<the job's folder>")), f"job {one.label()}")
        try:
            cfg.check_new_run()
        except ConfigError as exc:
            raise ConfigError(f"job {one.label()}: {exc}") from None
    check_prior_inputs(cfg, styles or None)
    if cfg.init_from:  # a branch: the checkpoint it starts from, and iterations past it (the trainer's checks)
        from core.paths import resolve_project_path
        from core.rl.checkpoint import load_branch_point

        try:
            load_branch_point(resolve_project_path(cfg.init_from), cfg.iterations)
        except ConfigError as exc:
            raise ConfigError(f"job {spec.label()}: {exc}") from None


def resolve_entry(entry: str):
    """(train function, its module) for ``module:function``; ImportError/AttributeError say which."""
    mod_name, fn_name = entry.split(":", 1)
    module = importlib.import_module(mod_name)
    return getattr(module, fn_name), module


def build_config(module, cfg: dict):
    """The config object the entry takes: its module's ``TrainerConfig`` if it has one, else the dict."""
    cls = getattr(module, "TrainerConfig", None)
    if cls is None:
        return cfg
    if hasattr(cls, "from_dict"):
        return cls.from_dict(cfg)
    fields = getattr(cls, "__dataclass_fields__", None)
    if fields is not None:
        unknown = sorted(set(cfg) - set(fields))
        if unknown:
            raise ValueError(f"the trainer has no config key(s) {unknown}")
    return cls(**cfg)


def _fail(rd: RunDir, message: str, code: int) -> int:
    rd.log(f"failed: {message}")
    if rd.status() != "failed":
        rd.event("failed", message=message)
    print(f"error: {message}", file=sys.stderr, flush=True)
    return code


def run(run_dir: str | Path) -> int:
    rd = RunDir(run_dir)
    rd.create()
    try:
        spec = JobSpec.from_dict(json.loads((rd.path / JOB_FILE).read_text(encoding="utf-8")))
    except Exception as exc:  # a bad job file must end in a clear event, whatever broke
        return _fail(rd, f"cannot read {rd.path / JOB_FILE}: {exc}", 2)
    try:
        import torch

        torch.set_num_threads(spec.torch_threads)
    except ImportError:
        pass
    try:
        train, module = resolve_entry(spec.entry)
    except (ImportError, AttributeError) as exc:
        return _fail(rd, f"the trainer {spec.entry!r} is not available: {type(exc).__name__}: {exc}", 3)
    signal.signal(signal.SIGTERM, _request_stop)
    niceness = os.nice(0) if hasattr(os, "nice") else 0
    rd.log(f"worker pid {os.getpid()}: {spec.entry} for {spec.label()} ({spec.iterations} iterations, "
           f"{spec.num_envs} envs, {spec.torch_threads} torch threads, nice {niceness})")
    try:
        cfg = build_config(module, trainer_config(spec, rd.path))
        params = inspect.signature(train).parameters
        if "callback" in params:
            train(cfg, callback=should_continue)
        else:
            train(cfg, should_continue)
    except Exception as exc:
        rd.log(traceback.format_exc())
        return _fail(rd, f"{type(exc).__name__}: {exc}", 4)
    if rd.status() not in ("finished", "failed"):
        rd.event("finished", stopped=_stop_requested)
    rd.log("stopped on request" if _stop_requested else "finished")
    return 0


def lower_priority(increment: int) -> int:
    """Raise this process's nice value by ``increment`` and return the new value.

    Called before torch or MuJoCo start threads: on Linux the nice value belongs to each thread
    and new threads inherit it from the one that makes them, so only the main thread's counts here.
    A platform without ``os.nice`` or a refusal leaves the priority as it was.

    Linux with autogroup scheduling (``/proc/sys/kernel/sched_autogroup_enabled``, on in most
    desktop kernels) shares the CPU between sessions first and applies nice values only within
    one, and the local runner starts each worker in a session of its own: there ``os.nice`` alone
    changes nothing against the studio (measured: the same frames/s at nice 0 and 10). So a worker
    that leads its own session also lowers its autogroup's nice; one started by hand in a
    terminal's session leaves that session's group alone.
    """
    if not hasattr(os, "nice"):
        return 0
    try:
        value = os.nice(max(0, increment))
    except OSError:
        return os.nice(0)
    if increment > 0 and os.getsid(0) == os.getpid():
        try:
            Path("/proc/self/autogroup").write_text(str(value))
        except OSError:  # no autogroup (another OS, a kernel without it): the nice value is all there is
            pass
    return value


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    nice = 0
    if len(argv) == 3 and argv[0] == "--nice":
        try:
            nice = int(argv[1])
        except ValueError:
            nice = -1
        argv = argv[2:]
    if len(argv) != 1 or nice < 0:
        print("usage: python -m core.jobs.worker [--nice N] RUN_DIR  (N >= 0)", file=sys.stderr)
        return 2
    lower_priority(nice)
    return run(argv[0])


if __name__ == "__main__":
    sys.exit(main())
