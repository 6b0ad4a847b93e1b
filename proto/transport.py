"""Zenoh sessions for the dino services: router, clients, QoS and defended handlers."""
from __future__ import annotations

import ctypes
import json
import logging
import os
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import zenoh

from .access import (ROUTER_CERT, USERS, access_control, read_credential, read_users, secrets_dir,
                     tls_files)
from .messages import MAX_PAYLOAD, WireError, decode

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
MSGPACK = zenoh.Encoding("application/msgpack")

log = logging.getLogger("dino.transport")


SHM_THRESHOLD = 64 << 10  # a message this large goes through the pool: batches, not stats
# Every service's pool, in MB: one default, so that dino up offers one --shm-mb for them all.
SHM_MB = 8


def _base_config(mode: str, shm_pool: int = 0) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    # No scouting: multicast does not work on loopback and must stay off on shared hosts, and
    # peers that gossip would reach each other around the router's access control.
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    # Shared memory between the processes of one host: a message sent from a session's pool
    # crosses as a reference that the router forwards without copying it. Every session
    # reads such messages; a session given ``shm_pool`` writes its large ones there (the
    # replay's batches, the actors' chunks, the learner's weights). Where the peer cannot map
    # the pool (another host or container), or a message is larger than the pool or finds
    # it full, the bytes go over TCP. Measured: half the CPU per batch of TCP
    # (docs/benchmarks.md, "Replay").
    c.insert_json5("transport/shared_memory/enabled", "true")
    _insert(c, "transport/shared_memory/transport_optimization", enabled=shm_pool > 0)
    if shm_pool:  # the pool is made on the first large message, which goes over TCP
        _insert(c, "transport/shared_memory/transport_optimization", pool_size=shm_pool,
                message_size_threshold=SHM_THRESHOLD)
    # A message larger than any valid payload is dropped by the link that receives it, before
    # it costs a router or a service its size in memory.
    c.insert_json5("transport/link/rx/max_message_size", str(MAX_PAYLOAD + 64 * 1024))
    return c


def router_config(listen: str, run: str | None = None, users: str | None = None) -> zenoh.Config:
    """A router on ``listen``; with ``users`` (a users file), only those users get a session,
    each limited to its role's keys of ``run`` (proto/access.py)."""
    c = _base_config("router")
    c.insert_json5("listen/endpoints", json.dumps([listen]))
    tls = listen.startswith("tls/")
    if users is not None:
        c.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users)))
        c.insert_json5("access_control", json.dumps(access_control(run, read_users(users), tls)))
        if tls:  # mutual TLS: clients show a certificate of the run's CA
            files = tls_files(Path(users).parent, ROUTER_CERT)
            _insert(c, "transport/link/tls", root_ca_certificate=files["ca"], enable_mtls=True,
                    listen_certificate=files["cert"], listen_private_key=files["key"])
    return c


def _insert(c: zenoh.Config, prefix: str, **values) -> None:
    for key, value in values.items():
        c.insert_json5(f"{prefix}/{key}", json.dumps(value))


def client_config(router: str, wait_for_router: bool = True,
                  credentials: str = "", shm_pool: int = 0) -> zenoh.Config:
    """A client of ``router``, authenticated by the user:password in file ``credentials``;
    with ``shm_pool`` bytes of shared memory to send its large messages through."""
    c = _base_config("client", shm_pool)
    if credentials:
        user, password = read_credential(credentials)
        _insert(c, "transport/auth/usrpwd", user=user, password=password)
        if router.startswith("tls/"):  # the user's certificate, beside its credentials
            files = tls_files(Path(credentials).parent, user)
            _insert(c, "transport/link/tls", root_ca_certificate=files["ca"], enable_mtls=True,
                    connect_certificate=files["cert"], connect_private_key=files["key"])
    c.insert_json5("connect/endpoints", json.dumps([router]))
    # Wait for the router instead of failing at once, and retry fast once it is gone.
    c.insert_json5("connect/timeout_ms", "-1" if wait_for_router else "3000")
    c.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}')
    return c


class RouterUnreachable(RuntimeError):
    pass


class SessionRefused(RuntimeError):
    """The router is there but refuses this session: no credentials, or wrong ones."""


def open_client(router: str, timeout_s: float | None = None,
                credentials: str = "", shm_pool: int = 0) -> zenoh.Session:
    """A client session connected to ``router``; RouterUnreachable after ``timeout_s``, or
    SessionRefused where the router answers but will not let these credentials in.

    The default timeout is DINO_ROUTER_TIMEOUT_S seconds (30), long enough for a router
    that starts at the same time.
    """
    if timeout_s is None:
        timeout_s = float(os.environ.get("DINO_ROUTER_TIMEOUT_S", "30"))
    config = client_config(router, wait_for_router=False, credentials=credentials,
                           shm_pool=shm_pool)
    deadline = time.monotonic() + timeout_s
    refused = 0
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            # Zenoh says "timeout" both when nobody listens and when the router turns the
            # session down; a router that accepts the TCP connection is there.
            refused = refused + 1 if _listening(router) else 0
            if refused >= 3:  # three handshakes of 3 s each: not a slow router
                who = f"the user in {credentials}" if credentials else "a client without credentials"
                raise SessionRefused(
                    f"the router at {router} refused {who}: pass --credentials with this "
                    f"service's file from the run's secrets (runs/<run>/secrets/)") from None
            if time.monotonic() >= deadline:
                raise RouterUnreachable(
                    f"no Zenoh router reachable at {router} after {timeout_s:.0f} s; start one "
                    f"with 'dino router --listen {router}' or pass --router") from None
            time.sleep(0.5)


def endpoint_host(endpoint: str) -> tuple[str, str, str]:
    """(protocol, host, port) of a Zenoh endpoint such as tcp/[::1]:7447."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    return proto, host.strip("[]"), port


def _listening(endpoint: str) -> bool:
    """Whether something accepts TCP connections at a tcp/host:port endpoint."""
    proto, host, port = endpoint_host(endpoint)
    if proto not in ("tcp", "tls") or not port.isdigit():
        return False
    try:
        with socket.create_connection((host, int(port)), timeout=1.0):
            return True
    except OSError:
        return False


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


_LARGE = 1 << 20  # a rejected payload this large has its heap handed back at once


TRIM_EVERY_S = 5.0
_last_trim = -TRIM_EVERY_S


def release_free_memory(now: bool = False) -> None:
    """Hand freed heap back to the OS, at most once every TRIM_EVERY_S unless ``now``:
    payloads decoded on Zenoh's threads leave glibc arenas holding tens of MB that would
    otherwise count as resident forever. Each trim costs a page fault for every page of
    free heap that is used again: trimming each second, the replay faulted some 1,600 times
    a second against 3 without (docs/benchmarks.md, "Pipeline")."""
    global _last_trim
    t = time.monotonic()
    if _LIBC is None or not (now or t - _last_trim >= TRIM_EVERY_S):
        return
    _last_trim = t
    _LIBC.malloc_trim(0)


try:
    _LIBC = ctypes.CDLL("libc.so.6")
    # Two heap arenas, not one per thread: a payload that Zenoh's threads reassemble would
    # otherwise leave a thread's own arena holding pages that malloc_trim cannot return
    # whole. Set here, before the process opens a session and so before its threads start.
    _LIBC.mallopt(-8, 2)  # M_ARENA_MAX
    # Large buffers from the heap, and freed heap kept between messages: a batch (1.4 MB)
    # or a chunk of frames is allocated, filled and freed many times a second, and with
    # glibc's defaults each is mapped and unmapped, a page fault per 4 KB (sampling and
    # encoding a batch took 6 ms instead of 0.5 ms on a 2-core VM). release_free_memory()
    # hands freed heap back every TRIM_EVERY_S instead. Weights (4.8 MB for the default
    # network, one message per 50 updates) and oversize payloads are still mapped.
    _LIBC.mallopt(-3, 4 << 20)  # M_MMAP_THRESHOLD: above the default batch and chunk
    _LIBC.mallopt(-1, 16 << 20)  # M_TRIM_THRESHOLD
except OSError:  # not glibc
    _LIBC = None


def defended(kind, handle: Callable, rejections: Rejections) -> Callable:
    """A Zenoh sample callback that decodes ``kind`` and never lets an exception out.

    A message with an ``actor`` field must arrive on that actor's own key (its last part).
    """

    def callback(sample: zenoh.Sample) -> None:
        where = str(sample.key_expr)
        try:
            msg = decode(sample.payload, kind)
            if getattr(msg, "actor", None) not in (None, where.rsplit("/", 1)[-1]):
                raise WireError("wrong_actor", f"{msg.actor!r} on {where}")
        except WireError as exc:
            rejections.add(exc.reason, where)
            msg = None
        if msg is None:
            # Out of the except block, the copy that decode made (its traceback held it) is
            # freed: what a large one cost goes back now, not at the next trim.
            if len(sample.payload) > _LARGE:
                release_free_memory(now=True)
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
    run: str = "dino"
    """The run whose services the router serves: they may use its keys only."""
    auth: Literal["on", "off"] = "on"
    """on: only the users in --users get a session, each limited to its role's keys; off: anyone who reaches --listen may use every key."""
    users: str = ""
    """The run's users file, from dino secrets (default: runs/<run>/secrets/users)."""


def run_router(settings: RouterSettings, stop: threading.Event) -> None:
    """Run a Zenoh router on ``settings.listen`` until ``stop`` is set."""
    listen = settings.listen
    users = None
    if settings.auth == "on":
        users = settings.users or str(secrets_dir("runs", settings.run) / USERS)
    config = router_config(listen, settings.run, users)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise RouterUnreachable(
            f"cannot listen on {listen} ({exc}); is another router running? pick --listen") from None
    with session:
        log.info("router listening on %s for run %s, %s", listen, settings.run,
                 f"users from {users}" if users else "open to anyone (--auth off)")
        while not stop.wait(5.0):
            release_free_memory()
