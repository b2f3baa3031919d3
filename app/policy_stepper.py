"""Steps a ``PolicyPlayer`` on a worker thread, one step at a time, so the GUI thread never runs the
simulation, the SMP reward or the per-body heat.

Architecture: no Qt. ``PolicyStepper`` owns one worker thread and the player it was handed; the
window's clock asks for a step (``request``) when one is due, picks the finished
``PlaybackSample`` up on a later tick (``poll``) and shows it. At most one step is in flight, so
the player's env is never more than one step ahead of what is on screen, and ``finish`` (pause,
single step, stop) waits for that step and returns it: once it has returned, the env is in the
state the window shows. A step that raises ends the stepping; ``poll``/``finish`` re-raise it on
the GUI thread, where the window reports it. Torch ops and MuJoCo's stepping release the GIL, so
the GUI thread keeps running while a step is computed.
"""
from __future__ import annotations

import threading

from app.policy_player import PlaybackSample, PolicyPlayer
from core.thread_priority import lower_current_thread
from core.torch_cpu import denormals_flushed


class PolicyStepper:
    def __init__(self, player: PolicyPlayer) -> None:
        self.player = player
        self._cv = threading.Condition()
        self._wanted = False  # a step was requested and has not started
        self._in_flight = False  # requested or running, not yet picked up
        self._result: PlaybackSample | None = None
        self._error: BaseException | None = None
        self._stopping = False
        self.native_id: int | None = None  # the OS thread's id, once it runs
        self._thread = threading.Thread(target=self._run, name="policy-stepper", daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        """A step is requested or running, or finished and not yet picked up."""
        with self._cv:
            return self._in_flight

    @property
    def ready(self) -> bool:
        """A finished step (or the error it raised) waits for ``poll``."""
        with self._cv:
            return self._result is not None or self._error is not None

    def request(self) -> bool:
        """Start one step unless one is already in flight; False when one was."""
        with self._cv:
            if self._in_flight or self._stopping:
                return False
            self._raise_error()
            self._in_flight = self._wanted = True
            self._cv.notify_all()
            return True

    def poll(self) -> PlaybackSample | None:
        """The finished step's sample, once (None while it runs or when none was requested)."""
        with self._cv:
            self._raise_error()
            return self._take()

    def finish(self, timeout: float = 60.0) -> PlaybackSample | None:
        """Wait for the step in flight and return its sample (None when none was in flight)."""
        with self._cv:
            if not self._cv.wait_for(lambda: not self._in_flight or self._result is not None
                                     or self._error is not None, timeout):
                raise TimeoutError(f"a policy step took longer than {timeout:.0f} s")
            self._raise_error()
            return self._take()

    def step_now(self, timeout: float = 60.0) -> PlaybackSample:
        """One step, waited for (after the one in flight, which is returned first if there was one)."""
        s = self.finish(timeout)
        if s is not None:
            return s
        self.request()
        return self.finish(timeout)

    def stop(self, timeout: float = 60.0) -> None:
        """Let a running step end, then end the thread (the player stays open: its owner closes it)."""
        with self._cv:
            self._stopping = True
            self._cv.notify_all()
        if threading.current_thread() is not self._thread and self._thread.is_alive():
            self._thread.join(timeout)

    # --- internals ------------------------------------------------------------------------------
    def _take(self) -> PlaybackSample | None:
        s, self._result = self._result, None
        if s is not None:
            self._in_flight = False
            self.player.deliver(s)  # the player's step count follows what the window was handed
        return s

    def _raise_error(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            self._in_flight = False
            raise err

    def _run(self) -> None:
        self.native_id = threading.get_native_id()
        lower_current_thread()  # the GUI thread, which shows the steps, comes first
        with denormals_flushed():  # this thread's own: where the policy and the reward run
            self._loop()

    def _loop(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._wanted or self._stopping)
                if self._stopping:
                    return
                self._wanted = False
            try:
                sample, error = self.player.compute_step(), None
            except Exception as exc:  # handed to the GUI thread, which reports it
                sample, error = None, exc
            with self._cv:
                self._result, self._error = sample, error
                if error is not None:
                    self._stopping = True  # no further steps: the window stops the policy
                self._cv.notify_all()
                if error is not None:
                    return
