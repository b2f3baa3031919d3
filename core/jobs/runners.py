"""Several runners behind one runner's interface: local worker processes and a Ray cluster in one queue.

Architecture: ``Runners`` holds a ``LocalRunner`` and, once it is given a Ray address, a
``RayRunner``; ``poll`` polls them all (one runner's trouble, an unreachable cluster, never
stops the others), every other call goes to the runner the job names (``JobSpec.runner``). The
studio's queue panel and the headless ``queue run`` command both drive one of these, so a
Ray address can be set, changed or cleared while local jobs run.
"""
from __future__ import annotations

from pathlib import Path

from core.errors import ConfigError, SMPError
from core.jobs.local_runner import LocalRunner, Progress, job_log_text, job_progress
from core.jobs.queue import Job, JobQueue
from core.jobs.ray_runner import RayRunner


class Runners:
    """Routes each job to its runner ("local" or "ray")."""

    def __init__(self, queue: JobQueue, *runners, ray_options: dict | None = None):
        """``ray_options``: keyword arguments for every ``RayRunner`` that ``set_ray`` makes."""
        self.queue = queue
        self.by_kind = {r.RUNNER: r for r in runners}
        self.ray_options = dict(ray_options or {})

    @property
    def runners(self) -> tuple[str, ...]:
        return tuple(self.by_kind)

    @property
    def ray(self) -> RayRunner | None:
        return self.by_kind.get(RayRunner.RUNNER)

    def set_ray(self, address: str | None) -> RayRunner | None:
        """Use the Ray cluster at ``address`` for "ray" jobs (None or "": none). The runner it
        replaces disconnects in the background; its jobs go on and the new one picks them up by
        name. Connecting starts in the background (``RayRunner.begin_connect``), also when the
        address is the current one (a retry). A malformed address is a ``ConfigError`` now and
        changes nothing."""
        address = (address or "").strip()
        old = self.ray
        if old is not None and old.address == address:
            old.begin_connect()
            return old
        new = RayRunner(self.queue, self._runs_root(), address, **self.ray_options) if address else None
        if old is not None:
            old.shutdown(stop_workers=False, block=False)
            del self.by_kind[RayRunner.RUNNER]
        if new is not None:
            self.by_kind[RayRunner.RUNNER] = new
            new.begin_connect()
        return new

    def _runs_root(self) -> Path:
        for r in self.by_kind.values():
            return r.runs_root
        raise ConfigError("Runners needs a local runner to know the runs folder")

    def connect(self) -> None:
        """Connect every runner that has a cluster (``RayUnavailableError`` now, not at the first poll)."""
        for r in self.by_kind.values():
            if hasattr(r, "connect"):
                r.connect()

    def _of(self, job_id: str):
        job = self.queue.get(job_id)
        r = self.by_kind.get(job.runner)
        if r is None:
            raise ConfigError(f"job {job.name} runs on {job.runner!r}, and no {job.runner} runner is set up "
                              f"(for Ray: give the studio a Ray cluster address, or `queue run --ray ADDRESS`)")
        return r

    def poll(self) -> None:
        first: SMPError | None = None
        for r in list(self.by_kind.values()):
            try:
                r.poll()
            except SMPError as exc:  # one runner's trouble (an unreachable cluster) never stops the others
                first = first or exc
        if first is not None:
            raise first

    def start(self, job: Job) -> None:
        self._of(job.id).start(job)

    def pause(self, job_id: str) -> None:
        self._of(job_id).pause(job_id)

    def resume(self, job_id: str) -> None:
        self._of(job_id).resume(job_id)

    def cancel(self, job_id: str) -> None:
        if not self.queue.cancel_if_queued(job_id):  # queued as the file has it now, or the runner stops it
            self._of(job_id).cancel(job_id)

    def shutdown(self, stop_workers: bool = False, timeout: float = 15.0) -> None:
        # the local runner last: its shutdown gives up this process's claim on the queue, which a Ray
        # runner still polling to stop its jobs would otherwise take again
        for r in sorted(self.by_kind.values(), key=lambda r: isinstance(r, LocalRunner)):
            if isinstance(r, RayRunner):
                r.shutdown(stop_workers=stop_workers, timeout=timeout)
            else:
                r.shutdown(stop_workers=stop_workers)

    def progress(self, job: Job) -> Progress:
        return job_progress(job)

    def log_text(self, job: Job, lines: int = 200) -> str:
        return job_log_text(job, lines)


def make_runner(queue: JobQueue, runs_root: str | Path, ray_address: str | None = None, **ray_options):
    """The runner for a queue: a ``LocalRunner``, or with ``ray_address`` local + Ray behind ``Runners``."""
    local = LocalRunner(queue, runs_root)
    if not ray_address:
        return local
    return Runners(queue, local, RayRunner(queue, runs_root, ray_address, **ray_options))
