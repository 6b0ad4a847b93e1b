import os
import socket
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

from bench.common import wait_for  # noqa: F401  (the tests take it from here)

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def dino(*args: str, **kwargs) -> subprocess.Popen:
    """``dino ARGS`` as a child process of the test, output captured."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", **kwargs.pop("env", {})}
    return subprocess.Popen([sys.executable, "-m", "cli", *args], cwd=kwargs.pop("cwd", ROOT),
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, **kwargs)


def credentials(runs_dir, run: str, user: str) -> str:
    """The credentials file dino up made for ``user`` of ``run``."""
    return str(Path(runs_dir) / run / "secrets" / user)


def browser_descendants(pid: int) -> list[psutil.Process]:
    """The Chromium and chromedriver processes under process ``pid``."""
    return [p for p in psutil.Process(pid).children(recursive=True)
            if "chrom" in p.name()]


def still_running(procs: list[psutil.Process]) -> list[psutil.Process]:
    """Those of ``procs`` that live on (a zombie is dead, awaiting its reaper)."""
    alive = []
    for p in procs:
        try:
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                alive.append(p)
        except psutil.NoSuchProcess:
            pass
    return alive


@pytest.fixture
def router_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


