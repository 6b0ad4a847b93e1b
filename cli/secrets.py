"""``dino secrets``: make (or complete) a run's credentials, for dino up's router, compose or
Kubernetes."""
from __future__ import annotations

import argparse
import os
import socket
import sys
from pathlib import Path

from proto.access import (HOSTS, ROLES, SHARED_ACTOR, TLS, USERS, CredentialsError, actor_user,
                          ensure_secrets, ensure_tls, read_users, secrets_dir)

KUSTOMIZATION = "kustomization.yaml"
# The Secret of each credentials file, by the names deploy/kubernetes/base's workloads mount.
SECRET_NAMES = {USERS: "dino-router", **{role: f"dino-{role}" for role in ROLES}}
HOST_SECRET = "dino-host-{}"  # a host folder's files, for deploy/kubernetes/node-routers


def add_flags(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__
    parser.add_argument("--run", default="dino", help="run id (default: dino)")
    parser.add_argument("--runs-dir", default="runs", help="folder of runs/<run>/ (default: runs)")
    parser.add_argument("--dir", default="", help="write here instead of <runs-dir>/<run>/secrets "
                                                  "(compose reads docker/secrets)")
    parser.add_argument("--actor", action="append", default=[], metavar="ID",
                        help="also a credential for the actor of this id, limited to its own "
                             "keys (repeat for more); restart the router to let it in")
    parser.add_argument("--host", default="", metavar="NAME",
                        help="also a credential for the router of host NAME (dino router "
                             "--connect), whose services are the --actor ids given (none: the "
                             "shared actor), and hosts/NAME/, all that host holds")
    parser.add_argument("--tls", action="store_true",
                        help="also a CA and certificates, for tls/ endpoints (mutual TLS: each "
                             "service shows its own certificate too); needs openssl")
    parser.add_argument("--tls-host", action="append", default=[], metavar="HOST",
                        help="a name or address clients reach the router by, for its "
                             "certificate (default: localhost, 127.0.0.1 and this host's name)")
    parser.add_argument("--kustomize", action="store_true",
                        help="also write kustomization.yaml beside them: a kustomize Component "
                             "that makes each role's file a Secret of its own (deploy/kubernetes "
                             "takes deploy/kubernetes/secrets), and one in each host folder "
                             "(deploy/kubernetes/node-routers takes hosts/nodes)")
    parser.add_argument("--owner", default="", metavar="UID[:GID]",
                        help="give the files to this user, the one the containers run as "
                             "(10001 for docker/Dockerfile's images); needs root")


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    folder = Path(args.dir) if args.dir else secrets_dir(args.runs_dir, args.run)
    try:
        written = [str(p.relative_to(folder)) for p in ensure_secrets(folder, args.actor, args.host)]
        if args.tls:
            hosts = args.tls_host or ["localhost", "127.0.0.1", socket.gethostname()]
            written += [f"{TLS}/{name}" for name in ensure_tls(folder, hosts)]
        if args.kustomize:
            write_kustomization(folder)
    except (CredentialsError, ValueError) as exc:
        print(f"dino secrets: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"dino secrets: error: cannot write {folder} ({exc.strerror})", file=sys.stderr)
        return 1
    if args.owner:
        uid, _, gid = args.owner.partition(":")
        try:
            for path in (folder, *folder.rglob("*")):
                os.chown(path, int(uid), int(gid or uid))
        except (ValueError, OSError) as exc:
            print(f"dino secrets: error: cannot give {folder} to {args.owner} ({exc})",
                  file=sys.stderr)
            return 1
    users = read_users(folder / USERS)
    print(f"credentials in {folder} (mode 0600, one user:password each): {', '.join(users)}; "
          f"new: {', '.join(written) or 'none'}")
    print(f"the router reads {folder / USERS}; each service reads its own file "
          f"({', '.join(ROLES[:2])}, {actor_user('<id>')} or {SHARED_ACTOR} for any actor)")
    if args.kustomize:
        print(f"kustomize makes the Secrets {', '.join(SECRET_NAMES.values())} of "
              f"{folder / KUSTOMIZATION} (kubectl apply -k deploy/kubernetes)")
        for host in _host_folders(folder):
            print(f"and a Secret {HOST_SECRET.format('<file>')} of each file of {host} "
                  f"({host / KUSTOMIZATION}; kubectl apply -k deploy/kubernetes/node-routers "
                  f"takes hosts/nodes)")
    return 0


def _host_folders(folder: Path) -> list[Path]:
    return sorted(p for p in (folder / HOSTS).glob("*") if p.is_dir())


def write_kustomization(folder: Path) -> None:
    """A kustomize Component of one Secret per role, each holding that role's file only;
    in each host folder, one of a Secret per file there (its router's, users, its actors')."""
    _write_component(folder, SECRET_NAMES, "one per role")
    for host in _host_folders(folder):
        files = sorted(p.name for p in host.iterdir()
                       if p.is_file() and p.name != KUSTOMIZATION and not p.name.endswith(".tmp"))
        _write_component(host, {f: HOST_SECRET.format(f) for f in files}, "one per file")


def _write_component(folder: Path, secrets: dict[str, str], which: str) -> None:
    lines = [f"# Written by dino secrets --kustomize: the files beside it as Secrets, {which}.",
             "apiVersion: kustomize.config.k8s.io/v1alpha1", "kind: Component",
             "secretGenerator:"]
    for file, name in secrets.items():
        lines += [f"  - name: {name}", f"    files: [{file}]"]
    (folder / KUSTOMIZATION).write_text("\n".join(lines) + "\n")
