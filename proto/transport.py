"""Zenoh sessions for the dino services: router, clients, QoS and defended handlers."""
from __future__ import annotations

import ctypes
import json
import logging
import os
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable

import zenoh

from .messages import MAX_PAYLOAD, WireError, decode

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
MSGPACK = zenoh.Encoding("application/msgpack")

log = logging.getLogger("dino.transport")


def _base_config(mode: str) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    # Multicast scouting does not work on loopback and must stay off on shared hosts.
    c.insert_json5("scouting/multicast/enabled", "false")
    # Zenoh's shared-memory pool (16 MB a process) buys nothing over TCP and counts as resident.
    c.insert_json5("transport/shared_memory/enabled", "false")
    # A message larger than any valid payload is dropped by the link that receives it, before
    # it costs a router or a service its size in memory.
    c.insert_json5("transport/link/rx/max_message_size", str(MAX_PAYLOAD + 64 * 1024))
    return c


def router_config(listen: str) -> zenoh.Config:
    c = _base_config("router")
    c.insert_json5("listen/endpoints", json.dumps([listen]))
    return c


def client_config(router: str, wait_for_router: bool = True) -> zenoh.Config:
    c = _base_config("client")
    c.insert_json5("connect/endpoints", json.dumps([router]))
    # Wait for the router instead of failing at once, and retry fast once it is gone.
    c.insert_json5("connect/timeout_ms", "-1" if wait_for_router else "3000")
    c.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}')
    return c


class RouterUnreachable(RuntimeError):
    pass


def open_client(router: str, timeout_s: float | None = None) -> zenoh.Session:
    """A client session connected to ``router``; RouterUnreachable after ``timeout_s``.

    The default timeout is DINO_ROUTER_TIMEOUT_S seconds (30), long enough for a router
    that starts at the same time.
    """
    if timeout_s is None:
        timeout_s = float(os.environ.get("DINO_ROUTER_TIMEOUT_S", "30"))
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(client_config(router, wait_for_router=False))
        except zenoh.ZError:
            if time.monotonic() >= deadline:
                raise RouterUnreachable(
                    f"no Zenoh router reachable at {router} after {timeout_s:.0f} s; start one "
                    f"with 'dino router --listen {router}' or pass --router") from None
            time.sleep(0.5)


def reliable_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Lossless stream: reliable transport, and the publisher blocks rather than drops."""
    return session.declare_publisher(key, encoding=MSGPACK,
                                     congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE)


def newest_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Each message supersedes the last (weights): reliable, but a receiver that stalls is
    skipped instead of holding the publisher (and everyone it publishes to) back."""
    return session.declare_publisher(key, encoding=MSGPACK,
                                     congestion_control=zenoh.CongestionControl.DROP,
                                     reliability=zenoh.Reliability.RELIABLE)


def status_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Periodic status: a lost sample is replaced by the next one, so never block on it."""
    return session.declare_publisher(key, encoding=MSGPACK,
                                     congestion_control=zenoh.CongestionControl.DROP)


class Rejections:
    """Counts rejected payloads per reason and logs them at a bounded rate."""

    def __init__(self, service: str, log_every_s: float = 5.0) -> None:
        self.counts: Counter[str] = Counter()
        self._service = service
        self._log_every_s = log_every_s
        self._last_log = 0.0
        self._lock = threading.Lock()

    def add(self, reason: str, where: str) -> None:
        with self._lock:
            self.counts[reason] += 1
            now = time.monotonic()
            if now - self._last_log >= self._log_every_s:
                self._last_log = now
                log.warning("%s rejected a payload on %s (%s); rejected so far: %s",
                            self._service, where, reason, dict(self.counts))

    def snapshot(self) -> dict:
        with self._lock:
            return dict(self.counts)


def release_free_memory() -> None:
    """Hand freed heap back to the OS: payloads decoded on Zenoh's threads leave glibc
    arenas holding tens of MB that would otherwise count as resident forever."""
    if _LIBC is not None:
        _LIBC.malloc_trim(0)


try:
    _LIBC = ctypes.CDLL("libc.so.6")
except OSError:  # not glibc
    _LIBC = None


def defended(kind, handle: Callable, rejections: Rejections) -> Callable:
    """A Zenoh sample callback that decodes ``kind`` and never lets an exception out.

    A message with an ``actor`` field must arrive on that actor's own key (its last part).
    """

    def callback(sample: zenoh.Sample) -> None:
        where = str(sample.key_expr)
        try:
            msg = decode(sample.payload.to_bytes(), kind)
            if getattr(msg, "actor", None) not in (None, where.rsplit("/", 1)[-1]):
                raise WireError("wrong_actor", f"{msg.actor!r} on {where}")
        except WireError as exc:
            rejections.add(exc.reason, where)
            return
        try:
            handle(msg, where)
        except Exception:  # a bug in a handler must not kill the subscriber thread
            rejections.add("handler_error", where)
            log.exception("handler for %s failed", where)

    return callback


@dataclass
class RouterSettings:
    listen: str = DEFAULT_ROUTER
    """Endpoint to listen on (tcp/0.0.0.0:7447 lets other machines in)."""


def run_router(settings: RouterSettings, stop: threading.Event) -> None:
    """Run a Zenoh router on ``settings.listen`` until ``stop`` is set."""
    listen = settings.listen
    try:
        session = zenoh.open(router_config(listen))
    except zenoh.ZError as exc:
        raise RouterUnreachable(
            f"cannot listen on {listen} ({exc}); is another router running? pick --listen") from None
    with session:
        log.info("router listening on %s", listen)
        while not stop.wait(5.0):
            release_free_memory()
