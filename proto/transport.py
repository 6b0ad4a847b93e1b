"""Zenoh sessions for the dino services: their configuration, opening a client, and QoS."""
from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path

import zenoh

from .access import read_credential, tls_files
from .messages import MAX_PAYLOAD

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
MSGPACK = zenoh.Encoding("application/msgpack")

SHM_THRESHOLD = 64 << 10  # a message this large goes through the pool: batches, not stats
# Every service's pool, in MB: one default, so that dino up offers one --shm-mb for them all.
SHM_MB = 8


def base_config(mode: str, shm_pool: int = 0) -> zenoh.Config:
    """What every session of the run has, router and clients alike."""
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
    # it full, the bytes go over TCP, at about twice the CPU per batch (docs/benchmarks.md,
    # "`dino bench replay`").
    c.insert_json5("transport/shared_memory/enabled", "true")
    insert_values(c, "transport/shared_memory/transport_optimization", enabled=shm_pool > 0)
    if shm_pool:  # the pool is made on the first large message, which goes over TCP
        insert_values(c, "transport/shared_memory/transport_optimization", pool_size=shm_pool,
                      message_size_threshold=SHM_THRESHOLD)
    # A message larger than any valid payload is dropped by the link that receives it, before
    # it costs a router or a service its size in memory.
    c.insert_json5("transport/link/rx/max_message_size", str(MAX_PAYLOAD + 64 * 1024))
    return c


def insert_values(c: zenoh.Config, prefix: str, **values) -> None:
    """Each of ``values`` at ``prefix/<name>`` of the config."""
    for key, value in values.items():
        c.insert_json5(f"{prefix}/{key}", json.dumps(value))


def connect_to(c: zenoh.Config, router: str, credentials: str = "") -> None:
    """Connect to ``router`` as the user:password in file ``credentials`` (none: as nobody),
    retrying fast once it is gone."""
    if credentials:
        user, password = read_credential(credentials)
        insert_values(c, "transport/auth/usrpwd", user=user, password=password)
        if router.startswith("tls/"):  # the user's certificate, beside its credentials
            files = tls_files(Path(credentials).parent, user)
            insert_values(c, "transport/link/tls", root_ca_certificate=files["ca"],
                          enable_mtls=True, connect_certificate=files["cert"],
                          connect_private_key=files["key"])
    c.insert_json5("connect/endpoints", json.dumps([router]))
    c.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}')


def client_config(router: str, wait_for_router: bool = True,
                  credentials: str = "", shm_pool: int = 0) -> zenoh.Config:
    """A client of ``router``, authenticated by the user:password in file ``credentials``;
    with ``shm_pool`` bytes of shared memory to send its large messages through."""
    c = base_config("client", shm_pool)
    connect_to(c, router, credentials)
    # Wait for the router instead of failing at once.
    c.insert_json5("connect/timeout_ms", "-1" if wait_for_router else "3000")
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
