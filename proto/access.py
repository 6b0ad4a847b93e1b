"""Who may say what: a run's credentials, and the router's access control built from them.

A run's credentials live in one folder (``runs/<run>/secrets/``, mode 0700), a file per
user holding ``user:password`` (mode 0600), and ``users``, the router's list of them all.
A user's name says its role:

- ``learner`` and ``replay``: the one learner and the one replay of the run;
- ``actor.<id>``: one actor, which may use only its own id's keys;
- ``actor``: any actor of the run, for hosts whose ids are not known ahead (compose
  replicas): it may use every actor id's keys, and nothing else;
- ``router.<host>``: the router of one host of services, linked to the run's router
  (``dino router --connect``): it may do there what the users of its host may, for them.
  ``hosts/<host>/`` holds what that host needs: its router's credentials (``router``), the
  users it lets in (``users``: its actors) and their credentials (``dino secrets --host``).

The router lets a user do only what its role's row in ``_permissions`` names, on the run's
own keys; everything else, and every other run's keys, is denied.

Over TLS (a ``tls/`` endpoint) the folder's ``tls/`` holds the run's CA (``ca.pem``), the
router's certificate and each user's client certificate, whose common name is the user:
a service then needs both its password and its certificate (``dino secrets --tls``).
"""
from __future__ import annotations

import ipaddress
import os
import re
import secrets as _secrets
import subprocess
import tempfile
from pathlib import Path

from .keys import Keys

SECRETS = "secrets"  # runs/<run>/secrets
USERS = "users"  # the router's file: every user of the run, one "user:password" a line
SHARED_ACTOR = "actor"
ROLES = ("learner", "replay", SHARED_ACTOR)
TLS = "tls"  # runs/<run>/secrets/tls: ca.pem, router.pem/.key, <user>.pem/.key
CA = "ca.pem"
ROUTER_CERT = "router"
CERT_DAYS = "3650"  # how long the run's CA and certificates hold
HOSTS = "hosts"  # runs/<run>/secrets/hosts/<host>: what one host of services holds
HOST_ROUTER = "router"  # a host's router is the user router.<host>; its file there is "router"
_HOST_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


class CredentialsError(ValueError):
    pass


def tls_files(folder: Path, name: str) -> dict[str, str]:
    """The CA, certificate and key of ``name`` (a user, or the router) in a secrets folder;
    CredentialsError where one is missing."""
    tls = Path(folder) / TLS
    files = {"ca": tls / CA, "cert": tls / f"{name}.pem", "key": tls / f"{name}.key"}
    for path in files.values():
        if not path.is_file():
            raise CredentialsError(f"no {path} for a tls/ endpoint; make the run's certificates "
                                   f"with 'dino secrets --tls', or use a tcp/ endpoint")
    return {k: str(v) for k, v in files.items()}


def secrets_dir(runs_dir: str | Path, run: str) -> Path:
    return Path(runs_dir) / run / SECRETS


def actor_user(actor_id: str) -> str:
    return f"{SHARED_ACTOR}.{actor_id}"


def router_user(host: str) -> str:
    """The user of the router of ``host``; CredentialsError for a name that cannot be one."""
    if not _HOST_NAME.fullmatch(host):
        raise CredentialsError(f"host name {host!r} must be 1-64 letters, digits, '.', '_' or "
                               f"'-', starting with a letter or a digit")
    return f"{HOST_ROUTER}.{host}"


def ensure_secrets(folder: Path, actor_ids: list[str] = (), host: str = "") -> list[Path]:
    """Make the credentials the run needs in ``folder``, keeping those already there; with
    ``host``, those of that host's router too, and the host's folder (``actor_ids`` are its
    actors; none: the shared ``actor``).

    Returns the files written. Passwords never leave these files.
    """
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o700)
    written = []
    users = {}
    for user in (*ROLES, *map(actor_user, actor_ids), *([router_user(host)] if host else [])):
        path = folder / user
        if not path.is_file():
            _write_private(path, f"{user}:{_secrets.token_urlsafe(24)}\n")
            written.append(path)
        users[user] = read_credential(path)[1]
    for path in folder.iterdir():  # actors and hosts added earlier keep their credentials
        if (path.name not in users and path.name.startswith((SHARED_ACTOR + ".", HOST_ROUTER + "."))
                and not path.name.endswith(".tmp")):  # not one a crash left half written
            users[path.name] = read_credential(path)[1]
    _write_private(folder / USERS, "".join(f"{u}:{p}\n" for u, p in sorted(users.items())))
    if host:
        local = [actor_user(a) for a in actor_ids] or [SHARED_ACTOR]
        written += _ensure_host(folder / HOSTS / host, router_user(host), local, users)
    return written


def _ensure_host(place: Path, router: str, local: list[str], passwords: dict[str, str]) -> list[Path]:
    """A host's folder: its router's credentials, the users it lets in (``local`` and those it
    let in before) and each one's credentials. Returns the files it did not hold before."""
    place.mkdir(mode=0o700, parents=True, exist_ok=True)
    had = read_users(place / USERS) if (place / USERS).is_file() else []
    members = sorted({*had, *local} & passwords.keys())
    files = {HOST_ROUTER: [router], USERS: members, **{u: [u] for u in members}}
    written = [place / name for name in files if not (place / name).is_file()]
    for name, lines in files.items():
        _write_private(place / name, "".join(f"{u}:{passwords[u]}\n" for u in lines))
    return written


def host_users(folder: str | Path, users: list[str]) -> dict[str, list[str]]:
    """For each host's router among ``users``, the users of its host (``hosts/<host>/users``
    in the secrets folder ``folder``); a router whose host has no such file is left out."""
    out = {}
    for user in users:
        role, _, host = user.partition(".")
        path = Path(folder) / HOSTS / host / USERS
        if role == HOST_ROUTER and host and path.is_file():
            out[user] = read_users(path)
    return out


def _openssl(*args: str) -> None:
    out = subprocess.run(["openssl", *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise CredentialsError(f"openssl {args[0]} failed: {out.stderr.strip().splitlines()[-1:]}")


def _certificate(tls: Path, name: str, usage: str, sans: list[str]) -> None:
    """A P-256 key and a certificate of the run's CA, common name ``name``."""
    with tempfile.TemporaryDirectory() as tmp:
        csr, ext = Path(tmp) / "csr", Path(tmp) / "ext"
        ext.write_text(f"extendedKeyUsage={usage}\n"
                       + (f"subjectAltName={','.join(sans)}\n" if sans else ""))
        _openssl("req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                 "-keyout", str(tls / f"{name}.key"), "-out", str(csr), "-subj", f"/CN={name}")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(tls / CA), "-CAkey",
                 str(tls / "ca.key"), "-CAcreateserial", "-days", CERT_DAYS, "-extfile", str(ext),
                 "-out", str(tls / f"{name}.pem"))
    os.chmod(tls / f"{name}.key", 0o600)


def ensure_tls(folder: Path, hosts: list[str]) -> list[str]:
    """The run's CA, the router's certificate for ``hosts`` and a client certificate per
    user, keeping those already there; returns what was made."""
    tls = folder / TLS
    tls.mkdir(mode=0o700, exist_ok=True)
    made = []
    if not (tls / CA).is_file():
        _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                 "-keyout", str(tls / "ca.key"), "-out", str(tls / CA), "-days", CERT_DAYS,
                 "-subj", f"/CN=dino {folder.resolve().parent.name} CA")
        os.chmod(tls / "ca.key", 0o600)
        made.append(CA)
    if not (tls / f"{ROUTER_CERT}.pem").is_file():
        sans = [f"IP:{h}" if _is_ip(h) else f"DNS:{h}" for h in hosts]
        _certificate(tls, ROUTER_CERT, "serverAuth", sans)
        made.append(ROUTER_CERT)
    for user in read_users(folder / USERS):
        if not (tls / f"{user}.pem").is_file():
            _certificate(tls, user, "clientAuth", [])
            made.append(user)
    return made


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
        return True
    except ValueError:
        return False


def _write_private(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def read_credential(path: str | Path) -> tuple[str, str]:
    """The (user, password) in a credentials file; CredentialsError names the fix."""
    try:
        text = Path(path).read_text().strip()
    except OSError as exc:
        raise CredentialsError(f"cannot read credentials {path} ({exc.strerror}); make them "
                               f"with 'dino secrets --run RUN' (dino up does)") from None
    user, sep, password = text.partition(":")
    if not sep or not user or not password or "\n" in text:
        raise CredentialsError(f"credentials {path} must hold one line user:password")
    return user, password


def read_users(path: str | Path) -> list[str]:
    """The user names in a router's users file."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise CredentialsError(f"cannot read the users file {path} ({exc.strerror}); make it "
                               f"with 'dino secrets --run RUN', or run the router with "
                               f"--auth off") from None
    users = [line.partition(":")[0] for line in lines if line.strip()]
    if not users or any(":" not in line for line in lines if line.strip()):
        raise CredentialsError(f"users file {path} must hold user:password lines")
    return users


def _permissions(keys: Keys, actor: str | None) -> dict[str, dict[str, list[str]]]:
    """Per role, per Zenoh message kind, the keys its services may send or declare.

    ``actor`` is the one actor id an actor user may use; None: any.
    """
    if actor is None:
        puts = [keys.all_transitions, keys.all_episodes, keys.all_actor_status,
                keys.all_evaluations]
        asked = keys.all_evaluate
        token = keys.all_alive("actor")
    else:
        puts = [keys.transitions(actor), keys.episodes(actor), keys.actor_status(actor),
                keys.evaluations(actor)]
        asked = keys.evaluate(actor)
        token = keys.alive("actor", actor)
    return {
        "actor": {
            "put": puts,
            "query": [keys.credit, keys.weights_latest],
            "declare_subscriber": [keys.weights, keys.progress, asked],
            "liveliness_token": [token],
            # To tell "waiting for the replay" (or the learner) from a slow one.
            "declare_liveliness_subscriber": [keys.all_alive("replay"), keys.all_alive("learner")],
            "liveliness_query": [keys.all_alive("replay"), keys.all_alive("learner")],
        },
        "learner": {
            "put": [keys.weights, keys.progress, keys.priorities, keys.all_evaluate],
            "query": [keys.sample],
            "declare_queryable": [keys.weights_latest],
            "reply": [keys.weights_latest],
            "declare_subscriber": [keys.all_episodes, keys.all_actor_status, keys.replay_stats,
                                   keys.all_evaluations],
            "liveliness_token": [keys.all_alive("learner")],
            "declare_liveliness_subscriber": [keys.all_alive("actor"), keys.all_alive("replay")],
            "liveliness_query": [keys.all_alive("actor"), keys.all_alive("replay")],
        },
        "replay": {
            "put": [keys.replay_stats],
            "declare_queryable": [keys.sample, keys.credit],
            "reply": [keys.sample, keys.credit],
            "declare_subscriber": [keys.all_transitions, keys.priorities],
            "liveliness_token": [keys.all_alive("replay")],
            "declare_liveliness_subscriber": [keys.all_alive("learner")],
            "liveliness_query": [keys.all_alive("learner")],
        },
    }


# What the router may pass on to a run's own services: everything of the run. What each
# sends is limited on the way in (ingress) above.
_DELIVERED = ("put", "delete", "query", "reply", "declare_subscriber", "declare_queryable",
              "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


def _allowed(keys: Keys, user: str, hosted: list[str] = ()) -> dict[str, list[str]]:
    """Per Zenoh message kind, the keys ``user`` may send or declare: its role's row (nothing
    for a name of no role); for a host's router, every row of ``hosted``, its host's users."""
    role, _, name = user.partition(".")
    if role == HOST_ROUTER and name:
        merged: dict[str, list[str]] = {}
        for local in hosted:
            for message, key_exprs in _allowed(keys, local).items():
                merged[message] = list(dict.fromkeys([*merged.get(message, []), *key_exprs]))
        return merged
    if role not in ROLES or (name and role != SHARED_ACTOR):
        return {}
    try:
        return _permissions(keys, name or None)[role]
    except ValueError:  # an actor id that cannot be a key
        return {}


def access_control(run: str, users: list[str], tls: bool = False,
                   hosts: dict[str, list[str]] | None = None, uplink: list[str] = ()) -> dict:
    """The router's ``access_control`` configuration for ``run`` and these users; with
    ``tls`` a user must also present the client certificate of its name. ``hosts`` gives
    the users of each host whose router is among ``users`` (``host_users``).

    A host's own router is given ``uplink``, the network interfaces its link to the run's
    router leaves by: what comes down that link was checked on its way into the run's
    router, and the link, which carries no user name on this side, is known by them.
    """
    keys = Keys(run, shard=None)  # a role may use the keys of every replay shard
    rules = [{"id": "deliver", "permission": "allow", "flows": ["egress"],
              "messages": list(_DELIVERED), "key_exprs": [f"{keys.prefix}/**"]}]
    subjects = [{"id": "run", "usernames": list(users)}]
    policies = [{"id": "deliver", "rules": ["deliver"], "subjects": ["run"]}]
    if uplink:
        rules.append({**rules[0], "id": "relay", "flows": ["ingress"]})
        subjects.append({"id": "uplink", "interfaces": list(uplink)})
        policies.append({"id": "uplink", "rules": ["deliver", "relay"], "subjects": ["uplink"]})
    for user in users:
        allowed = _allowed(keys, user, (hosts or {}).get(user, []))
        if not allowed:
            continue  # a name of no role gets nothing
        for message, key_exprs in allowed.items():
            rid = f"{user}:{message}"
            rules.append({"id": rid, "permission": "allow", "flows": ["ingress"],
                          "messages": [message], "key_exprs": key_exprs})
            policies.append({"id": rid, "rules": [rid], "subjects": [f"user:{user}"]})
        subjects.append({"id": f"user:{user}", "usernames": [user],
                         **({"cert_common_names": [user]} if tls else {})})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
