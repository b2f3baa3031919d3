"""A worker thread that renders viewer frames, newest request first, so the GUI thread never rasterizes.

Architecture: no Qt. ``RenderThread`` owns a ``viewers.frame_renderer.SceneRenderer`` (made and
used only on its thread, which owns the GL context) and a mailbox of one request: ``submit``
replaces a request not yet started (a snapshot, latest wins: a frame of a pose that has already
moved on is not worth drawing), ``render_now`` puts a request ahead of it and waits for its frame
(screenshots, recordings, tests). Each finished frame goes to ``on_frame`` on the worker thread;
the Qt view turns that into a queued signal. MuJoCo's renderer and glReadPixels release the GIL
while they run, so Python on the GUI thread keeps going while a frame is drawn.
"""
from __future__ import annotations

import atexit
import threading
import weakref
from typing import Callable

from core.thread_priority import lower_current_thread
from viewers.frame_renderer import Frame, FrameRequest, SceneRenderer

_live: "weakref.WeakSet[RenderThread]" = weakref.WeakSet()
_atexit_registered = False
_atexit_lock = threading.Lock()


def _stop_all() -> None:
    for t in list(_live):
        t.stop()


def _register_atexit() -> None:
    """Stop the threads at exit before EGL's own atexit hook terminates the display under them.

    atexit runs hooks last-registered first; mujoco.egl registers its hook when the first context
    is made, so this is registered after that (from the worker, once its context exists).
    """
    global _atexit_registered
    with _atexit_lock:
        if not _atexit_registered:
            atexit.register(_stop_all)
            _atexit_registered = True


class _Waiter:
    def __init__(self, request: FrameRequest) -> None:
        self.request = request
        self.event = threading.Event()
        self.frame: Frame | None = None


class RenderThread:
    def __init__(self, on_frame: Callable[[Frame], None], name: str = "mujoco-view") -> None:
        self._on_frame = on_frame
        self._cv = threading.Condition()
        self._pending: FrameRequest | None = None
        self._urgent: list[_Waiter] = []
        self._stopping = False
        self._busy = False
        self.native_id: int | None = None  # the OS thread's id, once it runs
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        _live.add(self)
        self._thread.start()

    def submit(self, request: FrameRequest) -> None:
        """Render ``request`` when the thread is free, replacing one that has not started yet."""
        with self._cv:
            self._pending = request
            self._cv.notify()

    def render_now(self, request: FrameRequest, timeout: float = 30.0) -> Frame:
        """Render ``request`` next (after the frame in progress) and return its frame; blocks the caller."""
        w = _Waiter(request)
        with self._cv:
            if self._stopping:
                raise RuntimeError("the render thread was stopped")
            self._urgent.append(w)
            self._cv.notify()
        if not w.event.wait(timeout):
            raise TimeoutError(f"no frame within {timeout:.0f} s (is the machine overloaded?)")
        return w.frame

    def idle(self) -> bool:
        """Nothing in progress and nothing waiting."""
        with self._cv:
            return not self._busy and self._pending is None and not self._urgent

    def stop(self, timeout: float = 5.0) -> None:
        """Finish the frame in progress, free the GL context and end the thread."""
        with self._cv:
            self._stopping = True
            self._pending = None
            self._cv.notify()
        if threading.current_thread() is not self._thread and self._thread.is_alive():
            self._thread.join(timeout)

    def _run(self) -> None:
        self.native_id = threading.get_native_id()
        lower_current_thread()  # before the GL context exists: its rasterizer threads inherit this
        renderer = SceneRenderer()
        registered = False
        try:
            while True:
                with self._cv:
                    while not self._stopping and self._pending is None and not self._urgent:
                        self._cv.wait()
                    if self._stopping:
                        break
                    waiter = self._urgent.pop(0) if self._urgent else None
                    request = waiter.request if waiter is not None else self._pending
                    if waiter is None:
                        self._pending = None
                    self._busy = True
                frame = renderer.render(request)
                if not registered and renderer.gl_info:
                    _register_atexit()
                    registered = True
                with self._cv:
                    self._busy = False
                if waiter is not None:
                    waiter.frame = frame
                    waiter.event.set()
                self._on_frame(frame)
        finally:
            with self._cv:
                for w in self._urgent:
                    w.frame = Frame(w.request.seq, None, 0.0, error="the render thread was stopped")
                    w.event.set()
                self._urgent.clear()
            renderer.close()
