"""Bad input: one line that names the fix, a non-zero exit, no traceback."""
import subprocess
import sys

import pytest

from conftest import ROOT, dino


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
    (("replay", "--capacity", "-5"), ["--capacity", "expected 1 or more, got -5"]),
    (("learner", "--gamma", "1.5"), ["--gamma", "expected from 0 to 1"]),
    (("up", "--batch-size", "0"), ["--batch-size", "expected from 1 to 512"]),
    (("actor", "--chunk-steps", "5000"), ["--chunk-steps", "from 1 to 1024"]),
    (("up", "--log-interval-s", "0"), ["--log-interval-s", "expected more than 0"]),
    (("learner", "--lr", "fast"), ["--lr", "invalid float value", "fast"]),
    (("bench", "nope"), ["dino bench", "invalid choice: 'nope'", "pipeline", "--help"]),
    (("bench",), ["dino bench", "required: name", "--help"]),
    (("eval", "--episodes", "0"), ["dino eval", "--episodes", "expected 1 or more"]),
    (("eval", "--workers", "2", "--record", "x.gif"), ["--workers must be 1 with --record"]),
    (("eval", "--n-actions", "4"), ["--n-actions", "invalid choice", "2, 3"]),
    (("report",), ["dino report", "RUN_DIR", "--help"]),
    (("secrets", "--tls", "yes"), ["dino secrets", "unrecognized arguments: yes"]),
])
def test_bad_flags(args, words):
    rc, out = _run(*args)
    line = _one_line(out)
    assert rc == 2
    for word in words:
        assert word in line


@pytest.mark.parametrize("argv", [
    ("up", "--no-such-flag"), ("router", "--no-such-flag"), ("replay", "--no-such-flag"),
    ("learner", "--no-such-flag"), ("actor", "--no-such-flag"), ("eval", "--no-such-flag"),
    ("report", "results", "--no-such-flag"), ("secrets", "--no-such-flag"),
    ("bench", "--no-such-flag", "env"),  # after its name, a flag is the benchmark's own
])
def test_every_command_answers_a_bad_flag_with_one_line(argv):
    """Every command is parsed by the one parser: one line on stderr, from the command's
    own parser, which names the flag and the help that lists the right ones."""
    out = subprocess.run([sys.executable, "-m", "cli", *argv], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and out.stderr.endswith("\n"), out.stderr
    assert "unrecognized arguments: --no-such-flag" in out.stderr
    assert f"(see 'dino {argv[0]} --help')" in out.stderr


@pytest.mark.parametrize("env, words", [
    ({"DINO_ACTORS": "many"}, ["DINO_ACTORS", "int"]),
    ({"DINO_ALGO": "ppo"}, ["DINO_ALGO", "ddqn"]),
    ({"DINO_RESUME": "true"}, ["DINO_RESUME", "auto"]),
    ({"DINO_SAMPLES_PER_INSERT": "-1"}, ["DINO_SAMPLES_PER_INSERT", "expected 0 or more"]),
])
def test_bad_environment_variable(env, words):
    rc, out = _run("up", env=env)
    line = _one_line(out)
    assert rc == 2
    for word in words:
        assert word in line


def test_every_number_a_service_takes_has_a_range():
    """A flag out of its range is one line at the start, not a traceback deep in the
    service: every int and float setting declares its range (a seed may be any int)."""
    from actor.evaluation import EvalSettings
    from cli.services import SERVICES
    from cli.flags import options
    from cli.up import UpSettings
    for cls in (*(s.settings for s in SERVICES.values()), UpSettings, EvalSettings):
        for o in options(cls):
            if o.kind in (int, float) and o.choices is None and o.name != "seed":
                assert o.bounds is not None, f"{cls.__name__}.{o.name} has no Range"


def test_eval_s_policy_flag_names_every_policy():
    from actor.evaluation import EvalSettings
    from actor.policies import BASELINES
    from cli.flags import field_docs
    from proto.runs import WEIGHTS_FILE
    doc = field_docs(EvalSettings)["policy"]
    assert all(name in doc for name in (*BASELINES, "best", WEIGHTS_FILE)), doc


def test_resume_modes():
    import argparse

    from cli.flags import add_settings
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


@pytest.mark.slow
def test_a_service_that_cannot_start_stops_dino_up(tmp_path, router_endpoint):
    """Restarting cannot fix a start-up error: dino up stops, with the service's own line."""
    rc, out = _run("up", "--run", "nothing-here", "--resume", "yes", "--router", router_endpoint,
                   "--runs-dir", str(tmp_path), timeout=90)
    assert rc == 1
    assert "no checkpoint at" in out or "no replay snapshot at" in out
    assert "failed to start" in out and "Traceback" not in out
