"""docker compose, for real: the images built here, the stack up with 2 actors, scaled to 3
with a flag, read from the learner's log, down and up again on the same volume.

No Docker engine is needed: podman serves the Docker API that Compose talks to, and the
Debian base image is made locally with debootstrap (scripts/setup-containers.sh installs
both, docker/base-image.sh makes the image). Both are cached: a second run builds nothing.
"""
import dataclasses
import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

from conftest import ROOT, free_port, wait_for

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(os.geteuid() != 0, reason="podman, apt and debootstrap need root")]

COMPOSE_FILE = ROOT / "docker-compose.yml"
SERVICES = ("router", "host-router", "replay", "learner", "actor")
IMAGES = ("router", "replay", "learner", "actor")  # host-router runs the router's
# "... | env 167.7 steps/s (2961 total) | ... | actors 2"
THROUGHPUT = re.compile(r"env ([\d.]+) steps/s \((\d+) total\).*\| actors (\d+)")
# Well above each image (docker/README.md); the CUDA build of torch alone is several GB.
MAX_IMAGE_MB = {"router": 500, "replay": 2000, "learner": 2000, "actor": 2700}


def _clean_env() -> dict:
    """This environment without DINO_* settings: the compose file's defaults are under test."""
    return {k: v for k, v in os.environ.items() if not k.startswith("DINO_")}


def _run(cmd, env=None, timeout=900, check=True, log: Path | None = None):
    out = subprocess.run([str(c) for c in cmd], cwd=ROOT, env=env, text=True, timeout=timeout,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    if log is not None:
        with log.open("a") as f:
            f.write(f"$ {' '.join(map(str, cmd))}\n{out.stdout}\n")
    if check and out.returncode != 0:
        pytest.fail(f"{' '.join(map(str, cmd))} exited with {out.returncode}:\n{out.stdout[-4000:]}")
    return out


@pytest.fixture(scope="module")
def tools() -> Path:
    """Podman, Compose and hadolint, installed by scripts/setup-containers.sh if missing."""
    out = _run(["bash", "scripts/setup-containers.sh"], timeout=900)
    return Path(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def engine(tools, tmp_path_factory):
    """Environment for Compose: podman's Docker API on a socket of this test module only."""
    _run(["bash", "docker/base-image.sh"], timeout=600)
    folder = tmp_path_factory.mktemp("podman")
    sock = folder / "podman.sock"
    with (folder / "service.log").open("w") as log:
        service = subprocess.Popen(["podman", "system", "service", "--time=0", f"unix://{sock}"],
                                   stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        if not wait_for(sock.exists, timeout_s=30, every_s=0.2):
            pytest.fail(f"podman's API did not start: {(folder / 'service.log').read_text()}")
        yield {**_clean_env(), "DOCKER_HOST": f"unix://{sock}"}
    finally:
        service.send_signal(signal.SIGTERM)
        try:
            service.wait(timeout=10)
        except subprocess.TimeoutExpired:
            service.kill()
            service.wait()


def _settings_fields() -> dict[str, list[str]]:
    from actor.settings import ActorSettings
    from learner.settings import LearnerSettings
    from replay.settings import ReplaySettings
    # Every field, and the preset every service reads.
    return {name: [f.name for f in dataclasses.fields(cls)] + ["preset"] for name, cls in
            (("replay", ReplaySettings), ("learner", LearnerSettings), ("actor", ActorSettings))}


def test_compose_file_is_valid(tools):
    _run([tools / "docker-compose", "-f", COMPOSE_FILE, "config", "-q"], env=_clean_env())
    env = {**_clean_env(), "DINO_ACTORS": "3"}
    out = _run([tools / "docker-compose", "-f", COMPOSE_FILE, "config", "--format", "json"], env=env)
    config = json.loads(out.stdout)
    services = config["services"]
    assert set(services) == set(SERVICES)
    assert services["actor"]["deploy"]["replicas"] == 3, "DINO_ACTORS scales the actors"
    for name, svc in services.items():
        assert svc.get("healthcheck", {}).get("test"), f"{name} has no healthcheck"
        for dep in (svc.get("depends_on") or {}).values():
            assert dep["condition"] != "service_healthy", f"{name}'s start-up waits on a healthcheck"
        assert "DINO_ID" not in svc["environment"], "replicas need distinct ids"
    for name in ("replay", "learner"):
        mounts = {v["target"]: v for v in services[name]["volumes"]}
        assert mounts["/data/runs"]["type"] == "volume", f"{name}'s runs are on a named volume"
        assert services[name]["environment"]["DINO_RUNS_DIR"] == "/data/runs"
    for name in ("replay", "learner", "actor"):
        assert services[name]["environment"]["DINO_ROUTER"] == "tcp/router:7447"
        assert services[name]["environment"]["DINO_RUN"], "a fixed run id: down/up continues it"
    # Every flag of a service reaches it from the shell (or .env) as DINO_<FLAG>.
    fields = _settings_fields()
    every = {**_clean_env(), **{f"DINO_{f.upper()}": "1" for names in fields.values() for f in names}}
    out = _run([tools / "docker-compose", "-f", COMPOSE_FILE, "config", "--format", "json"], env=every)
    for name, names in fields.items():
        passed = json.loads(out.stdout)["services"][name]["environment"]
        missing = {f"DINO_{f.upper()}" for f in names} - set(passed) - {"DINO_ID"}
        assert not missing, f"{name} does not pass {sorted(missing)}"
    # Actors reach their own host's router alone, which is linked to the run's: on another
    # machine, to the router's machine.
    assert services["actor"]["networks"].keys() == {"actors"}
    assert services["host-router"]["environment"]["DINO_CONNECT"] == "tcp/central:7447"
    env["DINO_ROUTER"] = "tcp/192.0.2.1:7447"
    out = _run([tools / "docker-compose", "-f", COMPOSE_FILE, "config", "--format", "json"], env=env)
    services = json.loads(out.stdout)["services"]
    assert services["host-router"]["environment"]["DINO_CONNECT"] == env["DINO_ROUTER"]
    assert services["actor"]["environment"]["DINO_ROUTER"] == "tcp/router:7447"


def test_dockerfiles_pass_hadolint(tools):
    dockerfiles = sorted((ROOT / "docker").rglob("Dockerfile*"))
    assert dockerfiles
    for path in dockerfiles:
        _run([tools / "hadolint", path])


def _throughput(log_text: str) -> list[tuple[float, int, int]]:
    """(env steps/s, env steps total, actors alive) of every learner log line."""
    return [(float(m[1]), int(m[2]), int(m[3])) for m in THROUGHPUT.finditer(log_text)]


def test_stack_builds_scales_and_keeps_its_runs(engine, tools, tmp_path):
    project = f"dinotest{os.getpid()}"
    env = {**engine, "DINO_PROJECT": project, "DINO_ROUTER_PORT": str(free_port()),
           "DINO_LOG_INTERVAL_S": "3", "DINO_MIN_SIZE": "300", "DINO_RESTART": "no",
           "DINO_TORCH_INDEX": "", "DINO_ACTORS": "2", "COMPOSE_PARALLEL_LIMIT": "1",
           "DINO_SECRETS": str(tmp_path / "secrets")}
    transcript = tmp_path / "compose.log"
    # The stack's credentials, as its README says, for the containers' user.
    _run(["python3", "-m", "cli", "secrets", "--dir", env["DINO_SECRETS"], "--host", "compose",
          "--owner", "10001"])

    def compose(*args, check=True, timeout=300):
        return _run([tools / "docker-compose", "-f", COMPOSE_FILE, *args], env=env,
                    timeout=timeout, check=check, log=transcript)

    def learner_lines():
        return _throughput(compose("logs", "--no-color", "learner").stdout)

    def containers(service):
        return compose("ps", "-q", service).stdout.split()

    # Build. A cached build reads no torch wheel; only a build that must install torch gets
    # this machine's CPU wheel through the build context (and no PyTorch index).
    _run(["bash", "docker/local-context.sh"])
    if compose("build", check=False, timeout=1500).returncode != 0:
        _run(["bash", "docker/local-context.sh", "--wheel"])
        try:
            compose("build", timeout=1500)
        finally:
            _run(["bash", "docker/local-context.sh", "--no-wheel"])
    # Images that no tag reaches any more (an earlier build's) go; the cache of this one stays.
    _run(["podman", "image", "prune", "-f"], check=False, timeout=600)
    _check_images(tools, env)

    try:
        compose("up", "-d", "--no-build")
        # Two actors (DINO_ACTORS=2) find their host's router by its name and step.
        lines = wait_for(lambda: [ln for ln in learner_lines() if ln[2] == 2 and ln[1] > 0],
                         timeout_s=180, every_s=2)
        assert lines, f"the learner never saw 2 stepping actors:\n{compose('logs', '--no-color').stdout[-5000:]}"
        learner_id = containers("learner")

        # A third joins the running run: --scale adds it, nothing else is recreated. (With
        # podman's API Compose would otherwise recreate every container: podman reports a
        # network's name where Compose expects its id. Docker needs no --no-recreate.)
        compose("up", "-d", "--no-build", "--no-recreate", "--scale", "actor=3")
        assert len(containers("actor")) == 3
        assert containers("learner") == learner_id, "scaling recreated the learner"

        def three_and_growing():
            rows = [ln for ln in learner_lines() if ln[2] == 3]
            return rows if len(rows) >= 2 and rows[-1][1] > rows[0][1] and rows[-1][0] > 0 else None
        rows = wait_for(three_and_growing, timeout_s=180, every_s=2)
        assert rows, f"3 actors, env steps growing: {learner_lines()[-10:]}"

        # kill -9 of an actor: podman starts the same container again, with the same hostname,
        # so the same actor id. Its chunks are a new stream, every one stored.
        volume = Path(_run(["podman", "volume", "inspect", "--format", "{{.Mountpoint}}",
                            f"{project}_runs"]).stdout.strip())
        metrics = volume / "dino" / "metrics.jsonl"
        victim = containers("actor")[0]
        _run(["podman", "kill", "--signal", "KILL", victim])
        _run(["podman", "start", victim])
        restarted = time.monotonic()
        before = json.loads(metrics.read_text().splitlines()[-1])

        def stored_again():
            row = json.loads(metrics.read_text().splitlines()[-1])
            # The replay took the same id's new incarnation as a new stream, and stores on.
            return row if (row["actor_restarts"] > before["actor_restarts"]
                           and row["transitions"] > before["transitions"] + 500
                           and row["updates"] > before["updates"]) else None
        row = wait_for(stored_again, timeout_s=60, every_s=1)
        assert row, f"no inserts after the actor came back: {metrics.read_text().splitlines()[-1]}"
        took = time.monotonic() - restarted
        print(f"figures: an actor killed and started again under its id: a new stream, inserts "
              f"and updates growing {took:.1f} s after (ids {sorted(row['actor_policy_versions'])})")
        assert took < 30 + 3  # the log's window
        assert row["replay_duplicated_chunks"] == before["replay_duplicated_chunks"]

        for cid in compose("ps", "-q").stdout.split():  # the restarted actor's browser may be starting
            healthy = wait_for(lambda: _run(["podman", "healthcheck", "run", cid],
                                            check=False).returncode == 0, timeout_s=60, every_s=3)
            assert healthy, f"unhealthy container {cid}"

        compose("down", "--timeout", "15")
        assert not compose("ps", "-q", "-a").stdout.split(), "down left containers"
        kept = metrics.read_text().splitlines()
        assert len(kept) >= 4 and json.loads(kept[-1])["env_steps"] > 0

        # Up again on the same volume, with the defaults: the learner resumes the run
        # (DINO_RESUME=auto) and appends to its metrics.
        compose("up", "-d", "--no-build", "router", "learner")
        grown = wait_for(lambda: len(metrics.read_text().splitlines()) > len(kept) + 1,
                         timeout_s=90, every_s=2)
        assert grown, f"no new metrics after up:\n{compose('logs', '--no-color', 'learner').stdout[-3000:]}"
        rows = metrics.read_text().splitlines()
        assert rows[:len(kept)] == kept
        before, after = json.loads(kept[-1]), json.loads(rows[-1])
        assert after["updates"] >= before["updates"] > 0, "the checkpoint's updates were lost"
        assert after["weights_version"] >= before["weights_version"]
        assert containers("learner"), "the resumed learner exited"
    finally:
        compose("down", "-v", "--timeout", "15", check=False)
        leftover = _run(["podman", "ps", "-aq", "--filter", f"label=com.docker.compose.project={project}"],
                        check=False).stdout.split()
        if leftover:
            _run(["podman", "rm", "-f", "-t", "5", *leftover], check=False)
        assert not leftover, "containers were left behind"


def _check_images(tools, env) -> None:
    """Non-root, no pip, no apt lists, torch's CPU build, and sizes below their ceilings."""
    config = json.loads(_run([tools / "docker-compose", "-f", COMPOSE_FILE, "config", "--format",
                              "json"], env=env).stdout)
    sizes = {}
    for name in IMAGES:
        image = config["services"][name]["image"]
        info = json.loads(_run(["podman", "image", "inspect", image]).stdout)[0]
        sizes[name] = round(info["Size"] / 1e6)
        assert info["Config"]["User"] == "10001:10001", f"{name} runs as root"
        probe = ("test -z \"$(find /var/lib/apt/lists /var/cache/apt -type f ! -name lock)\""
                 " || echo found:apt-caches; "
                 "ls /opt/dino/bin | grep -q ^pip && echo found:pip; "
                 "test -d /root/.cache/pip -o -d /home/dino/.cache/pip && echo found:pip-cache; "
                 "for t in gcc cc make; do command -v $t >/dev/null && echo found:$t; done; "
                 "python3 -c 'import sys; assert sys.version_info[:2] == (3, 11)' || echo found:python")
        if name != "router":
            probe += ("; python3 -c 'import torch, sys; sys.exit(torch.version.cuda is not None "
                      "or not torch.__version__.endswith(\"+cpu\"))' || echo found:cuda-torch")
        out = _run(["podman", "run", "--rm", "--no-healthcheck", "--entrypoint", "/bin/sh", image,
                    "-c", probe])
        found = [w for w in out.stdout.split() if w.startswith("found:")]
        assert not found, f"{name}: {found}"
    print(f"image sizes (MB): {sizes}")
    for name, mb in sizes.items():
        assert mb < MAX_IMAGE_MB[name], f"{name} is {mb} MB"
