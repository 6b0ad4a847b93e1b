"""A router per host (dino router --connect): each host's services connect to a router on
their own host, linked to the run's router. A weights broadcast crosses each host's link
once, however many actors the host has, by the link's own byte counters; and the link
gives no one more than their credentials did: a host's router goes to the run's router as
its host, which may do there only what that host's own users may."""
import json
import os
import select
import shutil
import subprocess
import sys
import time

import pytest

from conftest import ROOT, dino, wait_for
from bench.netns import Procs, Star
from proto.access import (HOST_ROUTER, HOSTS, USERS, CredentialsError, access_control,
                          ensure_secrets, host_users, read_users)
from proto.keys import Keys
from proto.router import LinkError, router_config

RUN = "hosts"
LOCAL = "tcp/127.0.0.1:7447"  # in each host's namespace: that host's router
ACTORS = 4  # weight subscribers on each host, through its router


def in_namespaces(test):
    """A test of hosts as network namespaces: slow, and only as root with iproute2's ip."""
    for mark in (pytest.mark.slow,
                 pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root"),
                 pytest.mark.skipif(shutil.which("ip") is None, reason="needs iproute2's ip")):
        test = mark(test)
    return test


def test_dino_secrets_host_makes_all_the_host_holds(tmp_path):
    out = subprocess.run([sys.executable, "-m", "cli", "secrets", "--runs-dir", str(tmp_path),
                          "--run", "r", "--host", "b", "--actor", "b-0", "--actor", "b-1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    secrets = tmp_path / "r" / "secrets"
    host = secrets / HOSTS / "b"
    assert sorted(p.name for p in host.iterdir()) == ["actor.b-0", "actor.b-1", HOST_ROUTER, USERS]
    assert host.stat().st_mode & 0o777 == 0o700
    assert all(p.stat().st_mode & 0o777 == 0o600 for p in host.iterdir())
    # Its router lets in its own actors alone and goes to the run's router as router.b.
    assert read_users(host / USERS) == ["actor.b-0", "actor.b-1"]
    assert (host / HOST_ROUTER).read_text() == (secrets / "router.b").read_text()
    assert "router.b" in read_users(secrets / USERS)
    for actor in ("actor.b-0", "actor.b-1"):
        assert (host / actor).read_text() == (secrets / actor).read_text()
    # More actors later join the host's; a host without ids is the shared actor's.
    ensure_secrets(secrets, ["b-2"], "b")
    ensure_secrets(secrets, [], "c")
    assert read_users(host / USERS) == ["actor.b-0", "actor.b-1", "actor.b-2"]
    assert read_users(secrets / HOSTS / "c" / USERS) == ["actor"]
    assert (host / HOST_ROUTER).read_text() == (secrets / "router.b").read_text()
    with pytest.raises(CredentialsError, match="host name"):
        ensure_secrets(secrets, [], "../c")


def test_a_hosts_router_may_do_what_its_hosts_users_may(tmp_path):
    ensure_secrets(tmp_path, ["b-0", "b-1"], "b")
    ensure_secrets(tmp_path, [], "c")
    (tmp_path / "router.d").write_text("router.d:no-host-folder\n")
    ensure_secrets(tmp_path)
    users = read_users(tmp_path / USERS)
    acl = access_control("t", users, hosts=host_users(tmp_path, users))

    def allowed(user):
        return {(rule["messages"][0], key) for rule in acl["rules"]
                if rule["id"].startswith(f"{user}:") for key in rule["key_exprs"]}

    assert allowed("router.b") == allowed("actor.b-0") | allowed("actor.b-1")
    assert allowed("router.c") == allowed("actor")
    assert "router.d" in users and allowed("router.d") == set()
    assert not any("interfaces" in s for s in acl["subjects"]), "the run's router knows users only"


def test_a_hosts_router_listens_only_where_its_link_does_not_leave(tmp_path):
    """A service that reached it where its link leaves would pass for the link."""
    ensure_secrets(tmp_path, ["b-0"], "b")
    users = tmp_path / HOSTS / "b" / USERS
    for listen in ("tcp/0.0.0.0:7448", "tcp/127.0.0.1:7448"):  # a link to 127.0.0.1 leaves by lo
        with pytest.raises(LinkError, match="listens where its link"):
            router_config(listen, "t", str(users), LOCAL, str(users.parent / HOST_ROUTER))
    router = dino("router", "--listen", "tcp/0.0.0.0:7448", "--connect", LOCAL, "--run", "t",
                  "--users", str(users))
    out, _ = router.communicate(timeout=30)
    assert router.returncode == 1
    assert out.strip().splitlines()[-1].startswith("dino router: error: a host's router listens"), out


# Zenoh sessions in one namespace, driven one JSON line at a time: each line an operation,
# each answer a line (an {"error": ...} where it raised).
PROBE = r"""
import json, sys, threading
from pathlib import Path
import numpy as np
from actor.settings import ActorSettings
from proto.keys import Keys
from proto.transport import open_client
keys, actor = Keys(sys.argv[1]), ActorSettings()
sessions, policies, learner, heard, lock = {}, {}, {}, [], threading.Lock()

def hear(name):
    def on(sample):
        with lock:
            heard.append([name, str(sample.key_expr), sample.payload.to_bytes().decode(errors="replace")])
    return on

def run(op, name="", **a):
    if op == "open":
        sessions[name] = open_client(a["router"], timeout_s=a.get("timeout_s", 30),
                                     credentials=a["credentials"])
    elif op == "hear":
        sessions[name].declare_subscriber(a["key"], hear(name))
    elif op == "put":
        sessions[name].put(a["key"], name.encode())
    elif op == "heard":
        with lock:
            return list(heard)
    elif op == "follow":  # the actor's own subscription to the learner's weights
        from actor.service import EpsilonGreedy, follow_learner
        policies[name] = EpsilonGreedy(actor.n_actions, 0.0, np.random.default_rng(0), actor.dueling)
        follow_learner(sessions[name], keys, policies[name])
    elif op == "versions":
        for policy in policies.values():
            policy.refresh()
        return {n: p.version for n, p in policies.items()}
    elif op == "broadcaster":  # the learner's own broadcast; answers a payload's size
        from learner.broadcast import WeightsBroadcaster
        from proto.messages import encode
        from proto.network import QNetwork, to_weights
        learner["net"] = QNetwork(actor.n_actions, actor.dueling)
        learner["caster"] = WeightsBroadcaster(sessions[name], keys, 0, Path(a["checkpoints"]))
        return len(encode(to_weights(learner["net"], 1)))
    elif op == "broadcast":
        learner["caster"].publish(learner["net"])
        return learner["caster"].version
    return True

for line in sys.stdin:
    try:
        out = run(**json.loads(line))
    except Exception as exc:
        out = {"error": f"{type(exc).__name__}: {exc}"}
    print(json.dumps(out), flush=True)
for session in sessions.values():
    session.close()
"""


class ProbeError(RuntimeError):
    pass


class Probe:
    """A PROBE process in namespace ``ns``; calling it runs one operation there."""

    def __init__(self, ns: str, log) -> None:
        self.log = log
        with log.open("w") as err:
            self.proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-c", PROBE, RUN],
                                         cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=err, text=True, start_new_session=True)

    def __call__(self, op: str, wait_s: float = 60, **args):
        self.proc.stdin.write(json.dumps({"op": op, **args}) + "\n")
        self.proc.stdin.flush()
        if not select.select([self.proc.stdout], [], [], wait_s)[0]:
            pytest.fail(f"no answer to {op} in {wait_s} s: {self.log.read_text()[-2000:]}")
        line = self.proc.stdout.readline()
        if not line:
            pytest.fail(f"the probe exited: {self.log.read_text()[-2000:]}")
        out = json.loads(line)
        if isinstance(out, dict) and "error" in out:
            raise ProbeError(out["error"])
        return out

    def close(self) -> None:
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """The run's router in the central namespace; in each host's, a router linked to it."""
    folder = tmp_path_factory.mktemp("fleet")
    for host, n in (("h1", 2 * ACTORS), ("h2", ACTORS)):
        subprocess.run([sys.executable, "-m", "cli", "secrets", "--runs-dir", str(folder),
                        "--run", RUN, "--host", host,
                        *[f"--actor={host}-{j}" for j in range(n)]],
                       check=True, cwd=ROOT, capture_output=True)
    secrets = folder / RUN / "secrets"
    procs = Procs(folder)
    with Star(2) as star:
        try:
            procs.start("central", star.central, "-m", "cli", "router", "--run", RUN,
                        "--listen", "tcp/0.0.0.0:7447", "--users", str(secrets / USERS))
            for i in (1, 2):
                procs.start(f"router-h{i}", star.hosts[i - 1], "-m", "cli", "router", "--run", RUN,
                            "--connect", f"tcp/{star.central_ip(i)}:7447",
                            "--users", str(secrets / HOSTS / f"h{i}" / USERS))
            yield star, secrets, folder
            for name, proc in procs.procs:
                assert proc.poll() is None, f"{name} exited: {procs.log(name)[-2000:]}"
        finally:
            procs.stop()
    assert not procs.left_behind(), f"processes left behind: {procs.left_behind()}"


@pytest.fixture
def probes(fleet, tmp_path):
    """A probe in the central namespace and one in each host's."""
    star, _, _ = fleet
    started = [Probe(ns, tmp_path / f"probe-{i}.log")
               for i, ns in enumerate((star.central, *star.hosts))]
    yield started
    for probe in started:
        probe.close()


def _copies(star, learner, hosts, broadcasts: int, size: int) -> list[float]:
    """Weights payloads down each host's link per broadcast, over ``broadcasts`` of them, once
    every subscriber on every host holds the last."""
    before = [star.sent_down(i) for i in (1, 2)]
    for _ in range(broadcasts):
        version = learner("broadcast")
        time.sleep(0.3)
    held = wait_for(lambda: all(min(h("versions").values()) == version for h in hosts), 30, 0.2)
    assert held, f"not every subscriber holds v{version}: {[h('versions') for h in hosts]}"
    time.sleep(0.5)  # nothing more of the last is on its way
    return [(star.sent_down(i) - b) / (broadcasts * size) for i, b in zip((1, 2), before)]


@in_namespaces
def test_weights_cross_each_hosts_link_once(fleet, probes):
    star, secrets, folder = fleet
    central, *hosts = probes
    central("open", name="learner", router=LOCAL, credentials=str(secrets / "learner"))
    size = central("broadcaster", name="learner", checkpoints=str(folder / "checkpoints"))
    for i, host in enumerate(hosts, 1):
        for j in range(ACTORS):
            name = f"h{i}-{j}"
            host("open", name=name, router=LOCAL,
                 credentials=str(secrets / HOSTS / f"h{i}" / f"actor.{name}"))
            host("follow", name=name)
    # Until every subscription has reached the learner, through both routers.
    reached = wait_for(lambda: central("broadcast") and all(
        min(h("versions").values()) > 0 for h in hosts), timeout_s=30, every_s=0.5)
    assert reached, [h("versions") for h in hosts]

    copies = _copies(star, central, hosts, broadcasts=5, size=size)
    print(f"figures: {size:,} B of weights a broadcast, {ACTORS} subscribers a host through its "
          f"router: {', '.join(f'{c:.3f}' for c in copies)} payloads down each host's link a "
          f"broadcast")
    assert all(0.9 <= c <= 1.1 for c in copies), copies

    # The same host's actors straight to the run's router instead: a copy each on the link.
    h1 = hosts[0]
    for j in range(ACTORS, 2 * ACTORS):
        h1("open", name=f"h1-{j}", router=f"tcp/{star.central_ip(1)}:7447",
           credentials=str(secrets / HOSTS / "h1" / f"actor.h1-{j}"))
        h1("follow", name=f"h1-{j}")
    wait_for(lambda: central("broadcast") and min(h1("versions").values()) > 0, 30, 0.5)
    direct = _copies(star, central, hosts, broadcasts=3, size=size)
    print(f"figures: with {ACTORS} more on host 1 connected to the run's router directly: "
          f"{direct[0]:.3f} payloads down its link a broadcast")
    assert direct[0] >= ACTORS + 0.5 and direct[1] <= 1.1, direct


@in_namespaces
def test_the_link_gives_no_one_more_than_their_credentials(fleet, probes):
    star, secrets, _ = fleet
    central, h1, h2 = probes
    t = Keys(RUN)
    host1 = secrets / HOSTS / "h1"
    central("open", name="replay", router=LOCAL, credentials=str(secrets / "replay"))
    central("hear", name="replay", key=t.all_transitions)
    for probe, name, folder in ((h1, "h1-0", host1), (h1, "h1-1", host1),
                                (h2, "h2-0", secrets / HOSTS / "h2")):
        probe("open", name=name, router=LOCAL, credentials=str(folder / f"actor.{name}"))
    for probe, name in ((h1, "h1-1"), (h2, "h2-0")):  # the actors h1-0 would forge weights for
        probe("hear", name=name, key=t.weights)
    # Host 1's router's own credentials, straight to the run's router.
    h1("open", name="router.h1", router=f"tcp/{star.central_ip(1)}:7447",
       credentials=str(host1 / HOST_ROUTER))
    allowed = [("h1-0", t.transitions("h1-0")), ("router.h1", t.transitions("h1-1"))]
    denied = [("h1-0", t.transitions("h1-1")), ("h1-0", t.transitions("h2-0")),
              ("h1-0", t.weights), ("router.h1", t.transitions("h2-0")),
              ("router.h1", t.weights)]

    def heard():
        return {(sender, key) for _, key, sender in central("heard")}

    # Sent again until every allowed one is heard: subscriptions take a moment to cross.
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not set(allowed) <= heard():
        for name, key in allowed + denied:
            h1("put", name=name, key=key)
        time.sleep(0.3)
    time.sleep(1.0)  # anything denied would have come by now too
    assert heard() == set(allowed)
    assert h1("heard") == [] and h2("heard") == [], "no forged weights reached an actor"
    # No credentials: no session at a host's router.
    with pytest.raises(ProbeError, match="RouterUnreachable|SessionRefused"):
        h1("open", name="nobody", router=LOCAL, credentials="", timeout_s=2)
