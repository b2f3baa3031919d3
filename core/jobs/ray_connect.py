"""Reaching a Ray head: address parsing, a cheap probe before Ray's own connect, and the one
error for "the cluster cannot be used" (``RayUnavailableError``, naming the address, the cause
and what to do). Pure Python and sockets; Ray is imported only by ``keep_loopback``.
"""
from __future__ import annotations

import contextlib
import os
import socket

from core.errors import ConfigError, SMPError

RAY_VERSION = "2.60.0"  # keep in step with pyproject.toml's "ray" extra
LOOPBACK = ("127.0.0.1", "localhost", "::1")


class RayUnavailableError(SMPError, ConnectionError):
    """The Ray cluster cannot be used: Ray is not installed, the address does not answer, or the
    driver process ended."""

    def __init__(self, address: str, problem: str, hint: str = ""):
        self.address = address
        self.problem = problem
        self.hint = hint
        hint = hint or ("Start the cluster (e.g. `ray start --head --port=6379` on the head node) or give the "
                        "right Ray address (host:port of the head's GCS, or ray://host:10001)")
        super().__init__(f"Ray cluster at {address}: {problem}. {hint}. The queue is unchanged: its Ray jobs keep "
                         f"their state and are picked up again once the cluster answers.")


def split_address(address: str) -> tuple[str, int | None]:
    """(host, port) of "host:port", "ray://host:port" or "[::1]:port"; port None when absent ("auto")."""
    a = address.strip()
    if "://" in a:
        a = a.split("://", 1)[1]
    a = a.split("/", 1)[0]
    if a.startswith("["):
        host, _, rest = a[1:].partition("]")
        port = rest.lstrip(":")
    elif a.count(":") == 1:
        host, port = a.split(":")
    else:
        host, port = a, ""
    try:
        return host, int(port) if port else None
    except ValueError:
        raise ConfigError(f"Ray address {address!r}: the port must be a number (host:port)") from None


H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"  # + empty SETTINGS


def probe(address: str, timeout: float) -> None:
    """Raise ``RayUnavailableError`` unless a gRPC (HTTP/2) server answers at the address.

    Ray's own connect retries for minutes against a port that accepts but stays silent, so
    this cheap check (the server's first SETTINGS frame) comes first. Skipped with RAY_USE_TLS.
    """
    host, port = split_address(address)
    if port is None:
        return
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            if os.environ.get("RAY_USE_TLS", "0").lower() in ("0", "", "false"):
                sock.sendall(H2_PREFACE)
                head = b""
                while len(head) < 9:
                    chunk = sock.recv(9 - len(head))
                    if not chunk:
                        break
                    head += chunk
                if len(head) < 9 or head[3] != 0x04:
                    raise RayUnavailableError(address, f"{host}:{port} answers, but not as a Ray head (no gRPC "
                                                       f"there; is it the dashboard or another service's port?)")
    except RayUnavailableError:
        raise
    except ConnectionRefusedError:
        raise RayUnavailableError(address, f"nothing listens on {host}:{port} (connection refused)") from None
    except socket.gaierror as exc:
        raise RayUnavailableError(address, f"unknown host {host!r} ({exc})") from None
    except (TimeoutError, socket.timeout):
        raise RayUnavailableError(address, f"no answer from {host}:{port} within {timeout:g} s") from None
    except OSError as exc:
        raise RayUnavailableError(address, f"cannot reach {host}:{port} ({exc})") from None


@contextlib.contextmanager
def keep_loopback(host: str):
    """While connecting to a cluster on this machine's loopback, keep Ray's node address 127.0.0.1.

    Ray replaces a loopback node address by the machine's outward address; a cluster started
    with the same patch (see tests/test_ray.py) lives on 127.0.0.1 only, and so must its drivers.
    """
    if host not in LOOPBACK:
        yield
        return
    from ray._private import services

    saved = services.resolve_ip_for_localhost, services.get_node_ip_address
    services.resolve_ip_for_localhost = lambda h: h
    services.get_node_ip_address = lambda address=None: "127.0.0.1"
    try:
        yield
    finally:
        services.resolve_ip_for_localhost, services.get_node_ip_address = saved


def first_line(exc: BaseException) -> str:
    lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
    return lines[0][:300] if lines else type(exc).__name__
