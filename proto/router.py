"""The Zenoh router of a run: its configuration and the ``dino router`` service.

A run has one central router; each other host of services may have a router of its own,
linked to it (``--connect``), so that what the central one sends to that host's services
(a weights broadcast) crosses the host's link once, whatever their number.
"""
from __future__ import annotations

import fcntl
import ipaddress
import json
import logging
import socket
import struct
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import zenoh

from .access import (HOST_ROUTER, ROUTER_CERT, USERS, access_control, host_users, read_users,
                     secrets_dir, tls_files)
from .heap import release_free_memory, tune_heap
from .transport import (DEFAULT_ROUTER, RouterUnreachable, base_config, connect_to,
                        endpoint_host, insert_values)

log = logging.getLogger("router")

_SIOCGIFADDR = 0x8915  # Linux: an interface's IPv4 address


class LinkError(ValueError):
    """A host's router cannot be linked as asked: bad --listen or --connect."""


def router_config(listen: str, run: str | None = None, users: str | None = None,
                  connect: str = "", credentials: str = "") -> zenoh.Config:
    """A router on ``listen``; with ``users`` (a users file), only those users get a session,
    each limited to its role's keys of ``run`` (proto/access.py).

    With ``connect``, the router of one host, linked to the run's router there as the user
    of file ``credentials``; it must listen on an address of its own host's services only,
    never where that link leaves (LinkError).
    """
    c = base_config("router")
    c.insert_json5("listen/endpoints", json.dumps([listen]))
    tls = listen.startswith("tls/")
    uplink = []
    if connect:
        if tls:
            raise LinkError(f"a host's router listens on tcp/ for its own host's services, not "
                            f"on {listen}; its link to {connect} may be tls/")
        uplink = _uplink_interfaces(listen, connect)
        connect_to(c, connect, credentials)
    if users is not None:
        c.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users)))
        names = read_users(users)
        acl = access_control(run, names, tls, host_users(Path(users).parent, names), uplink)
        c.insert_json5("access_control", json.dumps(acl))
        if tls:  # mutual TLS: clients show a certificate of the run's CA
            files = tls_files(Path(users).parent, ROUTER_CERT)
            insert_values(c, "transport/link/tls", root_ca_certificate=files["ca"],
                          enable_mtls=True, listen_certificate=files["cert"],
                          listen_private_key=files["key"])
    return c


def _uplink_interfaces(listen: str, connect: str) -> list[str]:
    """The interfaces a link to ``connect`` leaves by, checked against ``listen``: a service
    that reached the router on one of them would be taken for the link."""
    try:
        family, address = _resolve(connect)
        with socket.socket(family, socket.SOCK_DGRAM) as s:  # sends nothing: picks the route
            s.connect(address)
            local = s.getsockname()[0]
    except OSError as exc:
        raise LinkError(f"cannot reach {connect} ({exc}); pass the run's router as "
                        f"--connect tcp/<host>:<port>") from None
    uplink = interfaces_of(local)
    try:
        listen_ip = ipaddress.ip_address(_resolve(listen)[1][0])
    except OSError as exc:
        raise LinkError(f"cannot listen on {listen} ({exc}); pass --listen {DEFAULT_ROUTER}") from None
    if listen_ip.is_unspecified or set(interfaces_of(str(listen_ip))) & set(uplink):
        raise LinkError(f"a host's router listens where its link to {connect} does not leave "
                        f"({', '.join(uplink) or local}), for its own host's services only "
                        f"(--listen {DEFAULT_ROUTER}), not on {listen}; on the run's router's "
                        f"own host, services connect to that one")
    return uplink


def _resolve(endpoint: str) -> tuple[int, tuple]:
    """The address family and socket address of a tcp/host:port endpoint."""
    _, host, port = endpoint_host(endpoint)
    if not port.isdigit():
        raise OSError(f"no port in {endpoint}")
    family, _, _, _, address = socket.getaddrinfo(host, int(port), type=socket.SOCK_STREAM)[0]
    return family, address


def interfaces_of(ip: str) -> list[str]:
    """The names of this host's network interfaces that hold address ``ip``, as Zenoh's
    access control names a link's (by its local address)."""
    address = ipaddress.ip_address(ip)
    if address.version == 6:
        with open("/proc/net/if_inet6") as f:  # address in hex, index, prefix, scope, flags, name
            rows = [line.split() for line in f]
        return [r[5] for r in rows if ipaddress.ip_address(bytes.fromhex(r[0])) == address]
    names = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _, name in socket.if_nameindex():
            try:
                req = fcntl.ioctl(s.fileno(), _SIOCGIFADDR, struct.pack("256s", name.encode()[:15]))
            except OSError:  # no IPv4 address
                continue
            if socket.inet_ntoa(req[20:24]) == ip:
                names.append(name)
    return names


@dataclass
class RouterSettings:
    listen: str = DEFAULT_ROUTER
    """Endpoint to listen on (tcp/0.0.0.0:7447 lets other machines in; a host's router, with --connect, listens for its own host's services only)."""
    run: str = "dino"
    """The run whose services the router serves: they may use its keys only."""
    auth: Literal["on", "off"] = "on"
    """on: only the users in --users get a session, each limited to its role's keys; off: anyone who reaches --listen may use every key."""
    users: str = ""
    """The run's users file, from dino secrets (default: runs/<run>/secrets/users; a host's router: hosts/<host>/users, its own host's users)."""
    connect: str = ""
    """The run's router (tcp/central:7447) that this one, the router of one host, is linked to: this host's services connect here and what they say and hear crosses the link once; empty: this is the run's router."""
    credentials: str = ""
    """With --connect: the file of this host's router's user:password (default: the file router beside --users; dino secrets --host makes it)."""


def run_router(settings: RouterSettings, stop: threading.Event) -> None:
    """Run a Zenoh router on ``settings.listen`` until ``stop`` is set."""
    tune_heap()
    listen = settings.listen
    users = None
    credentials = ""
    if settings.auth == "on":
        users = settings.users or str(secrets_dir("runs", settings.run) / USERS)
        if settings.connect:
            credentials = settings.credentials or str(Path(users).parent / HOST_ROUTER)
    config = router_config(listen, settings.run, users, settings.connect, credentials)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise RouterUnreachable(
            f"cannot listen on {listen} ({exc}); is another router running? pick --listen") from None
    with session:
        log.info("router listening on %s for run %s, %s%s", listen, settings.run,
                 f"users from {users}" if users else "open to anyone (--auth off)",
                 f", linked to {settings.connect}" if settings.connect else "")
        while not stop.wait(5.0):
            release_free_memory()
