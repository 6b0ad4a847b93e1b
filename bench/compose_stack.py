"""The distributed system through docker compose (docker-compose.yml, --scale actor=N)
under a project name of its own: the images built, podman's Docker API started where no
DOCKER_HOST is set, the stack's figures read from the learner's metrics.jsonl."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .common import free_endpoint
from .metrics_spans import measure_metrics_spans, parse_rows
from .pipeline_figures import Figures
from .service_stack import LOG_INTERVAL_S

ROOT = Path(__file__).resolve().parent.parent


class Compose:
    """docker compose on docker-compose.yml under its own project name; podman's API if needed."""

    def __init__(self) -> None:
        tools = Path(os.environ.get("DINO_TOOLS_VENV", "/var/cache/dino/tools")) / "bin"
        binary = shutil.which("docker-compose") or str(tools / "docker-compose")
        if not Path(binary).exists():
            raise RuntimeError("no docker-compose: run scripts/setup-containers.sh")
        self.cmd = [binary, "-f", str(ROOT / "docker-compose.yml")]
        self.env = {**os.environ, "DINO_PROJECT": f"dinobench{os.getpid()}",
                    "DINO_ROUTER_PORT": free_endpoint().rsplit(":", 1)[1], "DINO_RUN": "bench",
                    "DINO_RESTART": "no", "DINO_LOG_INTERVAL_S": LOG_INTERVAL_S,
                    "DINO_SAMPLES_PER_INSERT": "0", "DINO_SNAPSHOT_INTERVAL_S": "0",
                    "COMPOSE_PARALLEL_LIMIT": "1"}
        # The stack's own credentials, for the containers' user, as its README makes them.
        self._secrets = tempfile.mkdtemp(prefix="dino-secrets-")
        subprocess.run([sys.executable, "-m", "cli", "secrets", "--dir", self._secrets,
                        "--owner", "10001"], check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
        self.env["DINO_SECRETS"] = self._secrets
        self._service = None
        self._folder = None
        if "DOCKER_HOST" not in os.environ:
            self._folder = tempfile.mkdtemp(prefix="dino-podman-")
            sock = Path(self._folder) / "podman.sock"
            self._service = subprocess.Popen(
                ["podman", "system", "service", "--time=0", f"unix://{sock}"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
            self.env["DOCKER_HOST"] = f"unix://{sock}"
            deadline = time.monotonic() + 30
            while not sock.exists():
                if time.monotonic() > deadline:
                    raise RuntimeError("podman's Docker API did not start")
                time.sleep(0.2)

    def __call__(self, *args: str, check: bool = True, timeout: float = 600) -> str:
        out = subprocess.run([*self.cmd, *args], env=self.env, cwd=ROOT, text=True,
                             timeout=timeout, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        if check and out.returncode != 0:
            raise RuntimeError(f"docker compose {' '.join(args)}: {out.stdout[-3000:]}")
        return out.stdout

    def build(self) -> None:
        """Build (cached after the first time) as the tests do: torch from a local wheel when
        this machine has one, else from DINO_TORCH_INDEX or the PyTorch CPU index."""
        subprocess.run(["bash", "docker/local-context.sh"], cwd=ROOT, check=True)
        if "DINO_TORCH_INDEX" in os.environ:
            self("build", timeout=3600)
            return
        self.env["DINO_TORCH_INDEX"] = ""
        try:
            self("build", timeout=3600)  # a cached torch layer needs no wheel
            return
        except RuntimeError:
            pass
        if subprocess.run(["bash", "docker/local-context.sh", "--wheel"], cwd=ROOT).returncode:
            del self.env["DINO_TORCH_INDEX"]
            self("build", timeout=3600)
            return
        try:
            self("build", timeout=3600)
        finally:
            subprocess.run(["bash", "docker/local-context.sh", "--no-wheel"], cwd=ROOT)

    def close(self) -> None:
        shutil.rmtree(self._secrets, ignore_errors=True)
        if self._service is not None:
            self._service.send_signal(signal.SIGTERM)
            try:
                self._service.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._service.kill()
            shutil.rmtree(self._folder, ignore_errors=True)


def measure_compose(c: Compose, n: int, rounds: int, seconds: float,
                    warmup_timeout_s: float) -> list[Figures]:
    """measure_metrics_spans() of the stack with ``n`` actors, up for this and down after."""
    c("up", "-d", "--no-build", "--scale", f"actor={n}")
    try:
        path = f"/data/runs/{c.env['DINO_RUN']}/metrics.jsonl"
        return measure_metrics_spans(
            lambda: parse_rows(c("exec", "-T", "learner", "cat", path, check=False)), n,
            rounds, seconds, warmup_timeout_s)
    finally:
        c("down", "-v", "--timeout", "15", check=False)
