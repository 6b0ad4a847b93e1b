"""Authentication and access control on a real Zenoh router: only the run's own services get
a session, and each may say only what its role may (proto/access.py)."""
import contextlib
import json
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from conftest import ROOT, dino, free_port
from proto.access import USERS, CredentialsError, actor_user, ensure_secrets
from proto.keys import Keys
from proto.router import router_config
from proto.transport import SessionRefused, client_config, open_client


@pytest.fixture
def secured(tmp_path, router_endpoint):
    """A router for run "t" with actor a0's own credentials, in this process. Its own
    subscriber on every key hears exactly what the access control let in."""
    secrets = tmp_path / "secrets"
    ensure_secrets(secrets, ["a0"])
    heard: list[str] = []
    lock = threading.Lock()

    def on_any(sample):
        with lock:
            heard.append(str(sample.key_expr))

    with zenoh.open(router_config(router_endpoint, "t", str(secrets / USERS))) as router:
        router.declare_subscriber("**", on_any)
        yield router_endpoint, secrets, heard


def _session(endpoint, secrets, user):
    return open_client(endpoint, timeout_s=10, credentials=str(secrets / user))


def test_each_role_may_put_only_its_own_keys(secured):
    endpoint, secrets, heard = secured
    t, other = Keys("t"), Keys("other")
    with _session(endpoint, secrets, actor_user("a0")) as a0, \
            _session(endpoint, secrets, "actor") as shared, \
            _session(endpoint, secrets, "learner") as learner, \
            _session(endpoint, secrets, "replay") as replay:
        allowed = [(a0, t.transitions("a0")), (a0, t.episodes("a0")), (a0, t.actor_status("a0")),
                   (shared, t.transitions("c-7")), (learner, t.weights), (learner, t.progress),
                   (learner, t.priorities), (replay, t.replay_stats)]
        denied = [(a0, t.weights), (a0, t.progress), (a0, t.transitions("a1")),
                  (a0, other.transitions("a0")), (shared, t.weights), (shared, other.transitions("c-7")),
                  (learner, t.transitions("a0")), (replay, t.weights), (replay, other.replay_stats)]
        # Sent again until every allowed one is heard: a session just opened may not yet know
        # of the router's subscriber. The denied ones go just as often.
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not set(k for _, k in allowed) <= set(heard):
            for session, key in allowed + denied:
                session.put(key, b"x")
            time.sleep(0.2)
        time.sleep(0.5)  # anything denied would have come by now too
    assert set(heard) == {k for _, k in allowed}


def test_only_the_replay_answers_its_queries(secured):
    endpoint, secrets, _ = secured
    t = Keys("t")
    with _session(endpoint, secrets, actor_user("a0")) as a0, \
            _session(endpoint, secrets, "actor") as forger, \
            _session(endpoint, secrets, "replay") as replay, \
            _session(endpoint, secrets, "learner") as learner:
        forger.declare_queryable(t.sample, lambda q: q.reply(t.sample, b"forged"))
        forger.declare_queryable(t.credit, lambda q: q.reply(t.credit, b"forged"))
        replay.declare_queryable(t.sample, lambda q: q.reply(t.sample, b"replay"))
        replay.declare_queryable(t.credit, lambda q: q.reply(t.credit, b"replay"))
        tokens: list[str] = []
        # With history: a token that reaches the router before this subscriber does is heard too.
        learner.liveliness().declare_subscriber(t.all_alive("actor"),
                                                lambda s: tokens.append(str(s.key_expr)),
                                                history=True)
        # Kept: a token no one holds is undeclared at once.
        own = a0.liveliness().declare_token(t.alive("actor", "a0"))
        other = a0.liveliness().declare_token(t.alive("actor", "a1"))  # not its own id
        deadline = time.monotonic() + 30  # until the declarations have reached everyone
        while time.monotonic() < deadline and not (
                tokens and any(r.ok for r in learner.get(t.sample, timeout=1))):
            time.sleep(0.1)
        time.sleep(0.5)  # what is denied would have come by now too
        samples = [r.ok.payload.to_bytes() for r in learner.get(t.sample, timeout=3) if r.ok]
        credit = [r.ok.payload.to_bytes() for r in a0.get(t.credit, timeout=3) if r.ok]
        asked = [r.ok.payload.to_bytes() for r in a0.get(t.sample, timeout=2) if r.ok]
        own.undeclare()
        other.undeclare()
    # Only the replay answers; batches are the learner's to ask for.
    assert samples == [b"replay"] and credit == [b"replay"] and asked == []
    assert set(tokens) == {t.alive("actor", "a0")}


def test_the_roles_that_need_them_may_watch_the_replay_and_the_learner(secured):
    """Actors may watch (subscribe to, query) alive/replay/* and alive/learner/*, the learner
    alive/replay/*, the replay alive/learner/*; no one else's liveliness is theirs to see. A
    session sees its own tokens whatever its rights: Zenoh matches them inside the session,
    where the router's access control never sees them."""
    endpoint, secrets, _ = secured
    t = Keys("t")
    users = {"a0": actor_user("a0"), "actor": "actor", "learner": "learner", "replay": "replay"}
    with contextlib.ExitStack() as opened:
        watchers = {name: opened.enter_context(_session(endpoint, secrets, user))
                    for name, user in users.items()}
        holds = {"replay": t.alive("replay", "0"), "learner": t.alive("learner", "0"),
                 "a0": t.alive("actor", "a0")}
        held = [watchers[name].liveliness().declare_token(key) for name, key in holds.items()]
        watched: dict[tuple[str, str], list[str]] = {}
        for name, session in watchers.items():
            for role in ("replay", "learner", "actor"):
                heard = watched.setdefault((name, role), [])
                session.liveliness().declare_subscriber(
                    t.all_alive(role), lambda s, heard=heard: heard.append(str(s.key_expr)),
                    history=True)

        def asked(session, role: str) -> set[str]:
            return {str(r.ok.key_expr) for r in session.liveliness().get(t.all_alive(role), timeout=2)
                    if r.ok}

        allowed = {("a0", "replay"), ("a0", "learner"), ("actor", "replay"), ("actor", "learner"),
                   ("learner", "replay"), ("learner", "actor"), ("replay", "learner")}
        deadline = time.monotonic() + 30  # until the declarations have reached everyone
        while time.monotonic() < deadline and not all(watched[k] for k in allowed):
            time.sleep(0.1)
        time.sleep(0.5)  # what is denied would have come by now too
        queried = {(name, role): asked(session, role) for name, session in watchers.items()
                   for role in ("replay", "learner", "actor")}
        for token in held:
            token.undeclare()
    own = {role: {t.alive(role, "a0" if role == "actor" else "0")}
           for role in ("replay", "learner", "actor")}
    for (name, role), heard in watched.items():
        expected = (own[role] if (name, role) in allowed else set()) | (
            own[role] & {holds.get(name)})
        assert set(heard) == expected, (name, role, "subscribed")
        assert queried[(name, role)] == expected, (name, role, "queried")


@pytest.mark.slow
def test_a_client_without_credentials_gets_no_session(secured):
    endpoint, _, _ = secured
    started = time.monotonic()
    with pytest.raises(SessionRefused, match="refused a client without credentials"):
        open_client(endpoint, timeout_s=20)
    print(f"figures: refused after {time.monotonic() - started:.1f} s")


@pytest.mark.slow
def test_a_wrong_password_gets_one_line_and_exit_1(secured, tmp_path):
    endpoint, secrets, _ = secured
    wrong = tmp_path / "wrong"
    wrong.write_text("learner:not-the-password\n")
    started = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "cli", "replay", "--router", endpoint, "--run", "t",
                          "--runs-dir", str(tmp_path / "runs"), "--credentials", str(wrong)],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "refused the user in" in lines[0] and "--credentials" in lines[0], out.stderr
    took = time.monotonic() - started
    print(f"figures: the replay exited 1 after {took:.1f} s: {lines[0]}")
    assert took < 30
    assert "not-the-password" not in out.stdout + out.stderr


def test_the_router_needs_its_users_file(tmp_path, router_endpoint):
    """--auth on (the default) with no users file: one line naming both fixes."""
    router = dino("router", "--listen", router_endpoint, "--run", "nothing-here",
                  "--users", str(tmp_path / "users"))
    out, _ = router.communicate(timeout=30)
    assert router.returncode == 1
    error = out.strip().splitlines()[-1]
    assert "dino secrets" in error and "--auth off" in error, out


def test_mutual_tls_needs_the_users_own_certificate(tmp_path):
    """dino secrets --tls; a tls/ endpoint: the password alone is not enough, and a
    certificate of another user gets the right password nowhere."""
    out = subprocess.run([sys.executable, "-m", "cli", "secrets", "--runs-dir", str(tmp_path),
                          "--run", "t", "--tls", "--actor", "a0"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    secrets = tmp_path / "t" / "secrets"
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    heard: list[str] = []
    t = Keys("t")
    with zenoh.open(router_config(endpoint, "t", str(secrets / USERS))) as router:
        router.declare_subscriber("**", lambda s: heard.append(str(s.key_expr)))
        with _session(endpoint, secrets, actor_user("a0")) as a0:
            a0.put(t.transitions("a0"), b"x")
            deadline = time.monotonic() + 5
            while not heard and time.monotonic() < deadline:
                time.sleep(0.05)
        # The learner's password beside actor a0's certificate.
        (tmp_path / "mixed" / "tls").mkdir(parents=True)
        (tmp_path / "mixed" / "learner").write_text((secrets / "learner").read_text())
        for name, source in (("ca.pem", "ca.pem"), ("learner.pem", "actor.a0.pem"),
                             ("learner.key", "actor.a0.key")):
            (tmp_path / "mixed" / "tls" / name).write_bytes((secrets / "tls" / source).read_bytes())
        with _session(endpoint, tmp_path / "mixed", "learner") as forger:
            forger.put(t.weights, b"forged")
            time.sleep(1)
        # A service without its certificate is told how to make one...
        (tmp_path / "nocert").mkdir()
        (tmp_path / "nocert" / "learner").write_text((secrets / "learner").read_text())
        with pytest.raises(CredentialsError, match="dino secrets --tls"):
            _session(endpoint, tmp_path / "nocert", "learner")
        # ... and a client that trusts the run's CA but shows no certificate gets no session.
        config = client_config(endpoint, wait_for_router=False)
        config.insert_json5("transport/link/tls/root_ca_certificate",
                            json.dumps(str(secrets / "tls" / "ca.pem")))
        with pytest.raises(zenoh.ZError):
            zenoh.open(config)
    assert heard == [t.transitions("a0")]
