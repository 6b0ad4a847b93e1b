"""The Zenoh router of a run: its configuration and the ``dino router`` service."""
from __future__ import annotations

import json
import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import zenoh

from .access import ROUTER_CERT, USERS, access_control, read_users, secrets_dir, tls_files
from .heap import release_free_memory, tune_heap
from .transport import DEFAULT_ROUTER, RouterUnreachable, base_config, insert_values

log = logging.getLogger("router")


def router_config(listen: str, run: str | None = None, users: str | None = None) -> zenoh.Config:
    """A router on ``listen``; with ``users`` (a users file), only those users get a session,
    each limited to its role's keys of ``run`` (proto/access.py)."""
    c = base_config("router")
    c.insert_json5("listen/endpoints", json.dumps([listen]))
    tls = listen.startswith("tls/")
    if users is not None:
        c.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(users)))
        c.insert_json5("access_control", json.dumps(access_control(run, read_users(users), tls)))
        if tls:  # mutual TLS: clients show a certificate of the run's CA
            files = tls_files(Path(users).parent, ROUTER_CERT)
            insert_values(c, "transport/link/tls", root_ca_certificate=files["ca"],
                          enable_mtls=True, listen_certificate=files["cert"],
                          listen_private_key=files["key"])
    return c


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
    tune_heap()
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
