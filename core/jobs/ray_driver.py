"""The Ray driver in a helper process: the studio (or the ``queue`` command) never calls Ray itself.

Architecture: ``ray.init`` and every later Ray call run in a child process,
``python -m core.jobs.ray_driver FD``, that this module starts and talks to over a socket pair.
Ray can block a connecting process for minutes against a head that is half there, and ends a
driver's process outright when the head's GCS stays unreachable (60 s by default); here either
costs only the helper. ``RayDriver`` is the caller's side: ``ready()`` never blocks and fails
with ``RayUnavailableError`` once the connect has taken ``connect_timeout`` plus
``SPAWN_SLACK_S`` (the helper is then killed), ``send`` queues a request whose answer reaches
a callback during a later ``pump``, and a helper that dies turns into one
``RayUnavailableError`` (with its last output) rather than anything in the caller.

The helper (``serve``) handles requests in order on one thread: connect, submit (create a
job's detached actor), status / signal / stop / kill of an actor by name, cluster resources.
Calls on actors are not waited for: their object refs are collected with ``ray.wait(timeout=0)``
between requests, so an actor still waiting for resources holds up nobody. The helper exits
when the caller's end of the socket closes, and is killed with it (parent-death signal) if the
caller dies mid-connect.

Messages are JSON with raw byte strings beside it (a run folder's files come back as bytes), not
pickles: nothing in the project unpickles, so no file or peer could ever make it run code.
"""
from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from core.errors import SMPError
from core.jobs.ray_connect import RAY_VERSION, RayUnavailableError, first_line, keep_loopback, probe, split_address

PROBE_TIMEOUT_S = 3.0
SPAWN_SLACK_S = 3.0  # the helper's start and the probe, on top of Ray's own connect time
CLOSE_WAIT_S = 5.0
_HEADER = struct.Struct("!Q")


# --- the wire: length-prefixed messages over a non-blocking socket ---------------------------
_BLOB = "$bytes"  # {"$bytes": i}: the i-th byte string after the JSON text


def encode(obj) -> bytes:
    """A message as bytes: its JSON text, then each byte string it holds. Tuples travel as lists;
    dict keys must be strings; anything else JSON lacks is a TypeError here, not at the other end."""
    blobs: list[bytes] = []

    def lift(o):
        if isinstance(o, (bytes, bytearray, memoryview)):
            blobs.append(bytes(o))
            return {_BLOB: len(blobs) - 1}
        if isinstance(o, dict):
            if not all(isinstance(k, str) for k in o):
                raise TypeError(f"message dict keys must be strings, got {sorted(map(repr, o))[:3]}")
            if _BLOB in o:
                raise TypeError(f"message dicts may not use the key {_BLOB!r}")
            return {k: lift(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [lift(v) for v in o]
        if o is None or isinstance(o, (bool, int, float, str)):
            return o
        raise TypeError(f"a message cannot carry {type(o).__name__} ({o!r:.60})")

    text = json.dumps(lift(obj), separators=(",", ":")).encode()
    parts = [_HEADER.pack(len(text)), text, _HEADER.pack(len(blobs))]
    for b in blobs:
        parts += [_HEADER.pack(len(b)), b]
    return b"".join(parts)


def decode(data: bytes):
    """The message ``encode`` wrote."""
    view, size = memoryview(data), _HEADER.size
    n = _HEADER.unpack_from(view)[0]
    text, at = bytes(view[size:size + n]), size + n
    count, at = _HEADER.unpack_from(view, at)[0], at + size
    blobs = []
    for _ in range(count):
        m = _HEADER.unpack_from(view, at)[0]
        blobs.append(bytes(view[at + size:at + size + m]))
        at += size + m

    def drop(o):
        if isinstance(o, dict):
            return blobs[o[_BLOB]] if len(o) == 1 and _BLOB in o else {k: drop(v) for k, v in o.items()}
        if isinstance(o, list):
            return [drop(v) for v in o]
        return o

    return drop(json.loads(text))


class Channel:
    """Whole messages over a stream socket; ``receive`` returns those complete so far."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.sock.setblocking(False)
        self._buf = bytearray()
        self.eof = False

    def send(self, obj, timeout: float | None) -> None:
        """Send one message; ``TimeoutError`` if the peer takes none of it for ``timeout`` s."""
        data = encode(obj)
        self.sock.settimeout(timeout)
        try:
            self.sock.sendall(_HEADER.pack(len(data)) + data)
        finally:
            self.sock.setblocking(False)

    def receive(self, timeout: float = 0.0) -> list:
        """Messages that arrived (waiting up to ``timeout`` s for the first); ``EOFError`` once the
        peer has closed and every message it sent was returned."""
        if not self.eof and not self._complete():
            readable, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
            while readable:
                try:
                    chunk = self.sock.recv(1 << 20)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    chunk = b""
                if not chunk:
                    self.eof = True
                    break
                self._buf += chunk
        out = []
        while self._complete():
            n = _HEADER.unpack_from(self._buf)[0]
            out.append(decode(bytes(self._buf[_HEADER.size:_HEADER.size + n])))
            del self._buf[:_HEADER.size + n]
        if not out and self.eof:
            raise EOFError("the other end closed")
        return out

    def _complete(self) -> bool:
        return len(self._buf) >= _HEADER.size and len(self._buf) >= _HEADER.size + _HEADER.unpack_from(self._buf)[0]

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()


# --- the caller's side ----------------------------------------------------------------------
Callback = Callable[[bool, object], None]


class RayDriver:
    """A helper process connected (or connecting) to the Ray cluster at ``address``."""

    def __init__(self, address: str, namespace: str, connect_timeout: float, log_path: str | Path):
        from core.paths import PROJECT_ROOT

        self.address = address
        self.connect_timeout = float(connect_timeout)
        self.connected = False
        self.info: dict = {}
        self._callbacks: dict[int, Callback | None] = {}
        self._next = 0
        self._error: RayUnavailableError | None = None
        self._t0 = time.monotonic()
        self.deadline = self._t0 + self.connect_timeout + SPAWN_SLACK_S
        log_path = Path(log_path)
        log_path.parent.mkdir(parents=True, exist_ok=True)
        big = log_path.exists() and log_path.stat().st_size > 2**20
        self._log = open(log_path, "wb" if big else "ab")  # one helper's story at a time, roughly
        self._log.write(f"--- ray driver for {address}, {time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode())
        self._log.flush()
        self._log_path, self._log_from = log_path, self._log.tell()
        ours, theirs = socket.socketpair()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = os.pathsep.join([str(PROJECT_ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        env.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        env.setdefault("RAY_gcs_server_port_wait_time_s", str(max(1, int(self.connect_timeout))))
        env.pop("QT_QPA_PLATFORM", None)
        try:
            # its own session: a Ctrl-C in the caller's terminal is the caller's to handle, not the helper's
            self.proc = subprocess.Popen([sys.executable, "-m", "core.jobs.ray_driver", str(theirs.fileno())],
                                         pass_fds=(theirs.fileno(),), cwd=PROJECT_ROOT, stdin=subprocess.DEVNULL,
                                         stdout=self._log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        except OSError as exc:
            ours.close()
            self._log.close()
            raise RayUnavailableError(address, f"cannot start the Ray driver process ({exc})") from None
        finally:
            theirs.close()
        self.chan = Channel(ours)
        self.send("connect", address, namespace, self.connect_timeout, callback=self._on_connect)

    # --- connecting -----------------------------------------------------------------------
    def _on_connect(self, ok: bool, value) -> None:
        if ok:
            self.connected = True
            self.info = dict(value)
        else:
            self._error = as_unavailable(self.address, value)

    def ready(self) -> bool:
        """True once connected; False while connecting. Never blocks. ``RayUnavailableError`` when
        the connect failed, the helper died, or the deadline passed (the helper is then killed)."""
        if self._error is None and not self.connected:
            try:
                self.pump()
            except RayUnavailableError as exc:  # the helper died before it answered
                self._error = exc
        if self._error is not None:
            self.close(wait=0)
            raise self._error
        if self.connected:
            return True
        if time.monotonic() > self.deadline:
            self.close(wait=0)
            raise RayUnavailableError(self.address, f"no connection within {self.deadline - self._t0:.0f} s "
                                      f"(Ray's connect did not return; the driver process was stopped)")
        return False

    def wait_ready(self) -> None:
        """Block until connected; ``RayUnavailableError`` by ``deadline`` at the latest."""
        while not self.ready():
            self.pump(timeout=0.05)

    @property
    def elapsed(self) -> float:
        return time.monotonic() - self._t0

    # --- requests -------------------------------------------------------------------------
    def send(self, op: str, *args, callback: Callback | None = None) -> int:
        """Queue a request; ``callback(ok, value)`` runs during a later ``pump`` (``value`` is the
        answer, or for ``ok`` False a dict with ``kind`` and ``message``)."""
        if self.proc.poll() is not None or self.chan.eof:
            raise self._gone()
        self._next += 1
        self._callbacks[self._next] = callback
        try:
            self.chan.send((self._next, op, args), timeout=5.0)
        except OSError:  # the helper takes nothing in 5 s (stuck), or has gone
            self.close(wait=0)
            raise self._gone() from None
        return self._next

    def pump(self, timeout: float = 0.0) -> None:
        """Run the callbacks of the answers that arrived. An ``SMPError`` from a callback is raised
        after the others have run; ``RayUnavailableError`` when the helper has gone."""
        try:
            messages = self.chan.receive(timeout)
        except EOFError:
            messages = None
        if not messages and self.proc.poll() is not None:
            messages = None  # exited; a child that kept its socket open must not hide that
        first: SMPError | None = None
        for req, ok, value in messages or ():
            cb = self._callbacks.pop(req, None)
            if cb is None:
                continue
            try:
                cb(ok, value)
            except SMPError as exc:  # e.g. the queue cannot save: the other answers still count
                first = first or exc
        if messages is None:
            raise self._gone()
        if first is not None:
            raise first

    def call(self, op: str, *args, timeout: float = 10.0):
        """Send and wait for the answer; ``RayUnavailableError`` when none comes within ``timeout``."""
        box: list = []
        self.send(op, *args, callback=lambda ok, v: box.append((ok, v)))
        end = time.monotonic() + timeout
        while not box:
            left = end - time.monotonic()
            if left <= 0:
                raise RayUnavailableError(self.address, f"the Ray driver gave no answer to {op!r} within {timeout:g} s")
            self.pump(min(left, 0.1))
        ok, value = box[0]
        if not ok:
            raise as_unavailable(self.address, value) if value.get("kind") == "unavailable" else \
                SMPError(f"Ray cluster at {self.address}: {op} failed: {value.get('message')}")
        return value

    # --- ending ---------------------------------------------------------------------------
    @property
    def alive(self) -> bool:
        return self.proc.poll() is None and not self.chan.eof

    def _gone(self) -> RayUnavailableError:
        rc = self.proc.poll()
        if rc is None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                rc = self.proc.wait(0.5)
        how = "is not answering" if rc is None else (
            f"was killed by {signal.Signals(-rc).name}" if rc < 0 and -rc in signal.valid_signals()
            else f"exited with code {rc}")
        tail = ""
        with contextlib.suppress(OSError):
            with open(self._log_path, "rb") as f:
                f.seek(self._log_from)
                lines = [ln for ln in f.read()[-4000:].decode("utf-8", "replace").splitlines() if ln.strip()]
                tail = " | ".join(lines[-3:])[:500]
        return RayUnavailableError(self.address, f"the Ray driver process (pid {self.proc.pid}) {how}"
                                   + (f"; its last output: {tail}" if tail else ""),
                                   hint=f"Its log is {self._log_path}; the runner connects again by itself")

    def close(self, wait: float = CLOSE_WAIT_S, block: bool = True) -> None:
        """End the helper: it sees the socket close, finishes the requests it has (an actor's
        removal, say), disconnects from Ray and exits; killed if it has not within ``wait`` s.
        The cluster's actors go on. ``block`` False: the waiting happens in a thread."""
        with contextlib.suppress(OSError):
            self.chan.sock.shutdown(socket.SHUT_WR)
        self.chan.eof = True
        if block:
            self._reap(wait)
        else:
            threading.Thread(target=self._reap, args=(wait,), name="ray-driver-reaper", daemon=True).start()

    def _reap(self, wait: float) -> None:
        try:
            self.proc.wait(wait)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self.chan.close()
        with contextlib.suppress(OSError):
            self._log.close()


def as_unavailable(address: str, value: dict) -> RayUnavailableError:
    if value.get("kind") == "unavailable":
        return RayUnavailableError(address, value["problem"], value.get("hint", ""))
    return RayUnavailableError(address, f"Ray could not connect ({value.get('message')})")


# --- the helper's side ----------------------------------------------------------------------
class _Gone(Exception):
    """No actor of that name on the cluster."""


class _Pending:
    def __init__(self, ref):
        self.ref = ref


class _Driver:
    """The helper's state: the Ray connection and the actor handles it has looked up."""

    def __init__(self):
        self.ray = None
        self.namespace = ""
        self.handles: dict[str, object] = {}
        self.pending: dict[object, int] = {}
        self._actor_cls = None

    def op_connect(self, address: str, namespace: str, timeout: float) -> dict:
        probe(address, min(PROBE_TIMEOUT_S, timeout))
        try:
            import ray
        except ImportError:
            raise RayUnavailableError(address, "Ray is not installed in this Python",
                                      f"Install it with `pip install -e '.[ray]'` (ray=={RAY_VERSION})") from None
        host, _ = split_address(address)
        try:
            with keep_loopback(host):
                ray.init(address=address, namespace=namespace, log_to_driver=False, logging_level="warning")
        except Exception as exc:
            raise RayUnavailableError(address, f"Ray could not connect ({type(exc).__name__}: {first_line(exc)})") \
                from None
        self.ray, self.namespace = ray, namespace
        return {"resources": ray.cluster_resources(), "pid": os.getpid(), "ray": ray.__version__}

    def _handle(self, name: str):
        h = self.handles.get(name)
        if h is None:
            try:
                h = self.ray.get_actor(name, namespace=self.namespace)
            except ValueError:
                raise _Gone(name) from None
            self.handles[name] = h
        return h

    def op_submit(self, name: str, options: dict, spec: dict, run_dir: str, grace: float) -> None:
        if self._actor_cls is None:
            from core.jobs.ray_actor import JobProcess

            self._actor_cls = self.ray.remote(JobProcess)
        self.handles[name] = self._actor_cls.options(**options).remote(spec, run_dir, grace)

    def op_status(self, name: str, local_dir: str, known: dict | None) -> _Pending:
        return _Pending(self._handle(name).status.remote(local_dir, known))

    def op_signal(self, name: str, sig: str) -> _Pending:
        return _Pending(self._handle(name).signal.remote(sig))

    def op_stop(self, name: str, placed_wait: float) -> str:
        """Cancel a job: "cancelling" (its worker was asked to stop) or "killed" (its actor was not
        placed on a node within ``placed_wait`` s, so nothing ran: the actor is removed). With
        ``placed_wait`` 0 the actor is known to run: no check, so its last files still come back."""
        h = self._handle(name)
        if placed_wait > 0:
            ready, _ = self.ray.wait([h.status.remote("", None)], timeout=placed_wait)
            if not ready:
                self.op_kill(name)
                return "killed"
        h.cancel.remote()
        return "cancelling"

    def op_kill(self, name: str) -> bool:
        try:
            h = self._handle(name)
        except _Gone:
            return False
        self.handles.pop(name, None)
        with contextlib.suppress(Exception):
            self.ray.kill(h)
        return True

    def op_resources(self) -> dict:
        return self.ray.cluster_resources()

    # --- the loop ---------------------------------------------------------------------------
    def handle(self, req: int, op: str, args: tuple, reply) -> None:
        fn = getattr(self, f"op_{op}", None)
        try:
            if fn is None:
                raise ValueError(f"unknown request {op!r}")
            if self.ray is None and op != "connect":
                raise RuntimeError("not connected to Ray")
            result = fn(*args)
        except Exception as exc:
            reply(req, False, _failure(exc))
            return
        if isinstance(result, _Pending):
            self.pending[result.ref] = req
        else:
            reply(req, True, result)

    def collect(self, reply) -> None:
        if not self.pending:
            return
        ready, _ = self.ray.wait(list(self.pending), num_returns=len(self.pending), timeout=0)
        for ref in ready:
            req = self.pending.pop(ref)
            try:
                value = self.ray.get(ref)
            except Exception as exc:
                reply(req, False, _failure(exc))
            else:
                reply(req, True, value)


def _failure(exc: BaseException) -> dict:
    if isinstance(exc, RayUnavailableError):
        return {"kind": "unavailable", "problem": exc.problem, "hint": exc.hint, "message": exc.problem}
    if isinstance(exc, _Gone):
        return {"kind": "gone", "message": f"no Ray actor {exc.args[0]!r} on the cluster"}
    kind = "died" if "Actor" in type(exc).__name__ else "error"  # RayActorError, ActorDiedError, ...
    return {"kind": kind, "message": f"{type(exc).__name__}: {first_line(exc)}"}


def _die_with_parent() -> None:
    """Linux: be killed when the process that started us dies, even mid-``ray.init``."""
    with contextlib.suppress(Exception):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG


def serve(fd: int) -> int:
    """The helper's main loop: answer requests until the caller closes its end."""
    _die_with_parent()
    chan = Channel(socket.socket(fileno=fd))
    driver = _Driver()

    def reply(req, ok, value):
        try:
            try:
                chan.send((req, ok, value), timeout=None)
            except TypeError as exc:  # a reply JSON cannot carry: the caller hears why, the helper lives on
                chan.send((req, False, {"kind": "error", "message": f"TypeError: {exc}"}), timeout=None)
        except OSError:
            chan.eof = True  # the caller has gone; the loop ends at the next receive

    while True:
        try:
            messages = chan.receive(0.02 if driver.pending else 0.5)
        except EOFError:
            break
        for req, op, args in messages:
            driver.handle(req, op, args, reply)
        if driver.ray is not None:
            driver.collect(reply)
    if driver.ray is not None:
        with contextlib.suppress(Exception):
            driver.ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(serve(int(sys.argv[1])))
