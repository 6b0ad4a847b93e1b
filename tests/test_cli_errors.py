"""Bad input: one line that names the fix, a non-zero exit, no traceback."""
import pytest

from conftest import dino


def _run(*args, env=None, timeout=60):
    proc = dino(*args, env=env or {})
    out, _ = proc.communicate(timeout=timeout)
    return proc.returncode, out.strip()


def _one_line(out: str) -> str:
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1, out
    assert "Traceback" not in out
    return lines[0]


@pytest.mark.parametrize("args, words", [
    (("up", "--algo", "sarsa-lambda"), ["--algo", "invalid choice", "dqn", "--help"]),
    (("up", "--actors", "two"), ["--actors", "two", "--help"]),
    (("up", "--actors", "0"), ["--actors", "1 or more"]),
    (("learner", "--algo", "ppo"), ["--algo", "ddqn"]),
    (("replay", "--resume", "maybe"), ["--resume", "invalid choice", "auto"]),
    (("up", "--resume"), ["--resume needs --run"]),
])
def test_bad_flags(args, words):
    rc, out = _run(*args)
    line = _one_line(out)
    assert rc == 2
    for word in words:
        assert word in line


@pytest.mark.parametrize("env, words", [
    ({"DINO_ACTORS": "many"}, ["DINO_ACTORS", "int"]),
    ({"DINO_ALGO": "ppo"}, ["DINO_ALGO", "ddqn"]),
    ({"DINO_RESUME": "true"}, ["DINO_RESUME", "auto"]),
])
def test_bad_environment_variable(env, words):
    rc, out = _run("up", env=env)
    line = _one_line(out)
    assert rc == 2
    for word in words:
        assert word in line


def test_resume_modes():
    import argparse

    from cli.settings import add_settings
    from replay.settings import ReplaySettings
    parser = argparse.ArgumentParser()
    add_settings(parser, ReplaySettings)
    assert parser.parse_args([]).resume == "no"
    assert parser.parse_args(["--resume"]).resume == "yes", "the flag alone continues the run"
    assert parser.parse_args(["--resume", "auto"]).resume == "auto"


@pytest.mark.parametrize("missing", ["DINO_CHROMIUM", "DINO_CHROMEDRIVER"])
def test_missing_browser(missing):
    for command in ("up", "actor"):
        rc, out = _run(command, env={missing: "/nonexistent/chrome-thing"})
        line = _one_line(out)
        assert rc == 1
        assert "apt-get install -y chromium chromium-driver" in line


@pytest.mark.parametrize("service", ["replay", "learner"])
def test_no_router(service, router_endpoint):
    rc, out = _run(service, "--router", router_endpoint, env={"DINO_ROUTER_TIMEOUT_S": "2"})
    line = _one_line(out)
    assert rc == 1
    assert router_endpoint in line and "dino router" in line


def test_a_service_that_cannot_start_stops_dino_up(tmp_path, router_endpoint):
    """Restarting cannot fix a start-up error: dino up stops, with the service's own line."""
    rc, out = _run("up", "--run", "nothing-here", "--resume", "yes", "--router", router_endpoint,
                   "--runs-dir", str(tmp_path), timeout=90)
    assert rc == 1
    assert "no checkpoint at" in out or "no replay snapshot at" in out
    assert "failed to start" in out and "Traceback" not in out
