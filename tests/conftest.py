import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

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


def browser_processes() -> list[str]:
    """Live Chromium and chromedriver processes (zombies are dead, awaiting their reaper)."""
    out = subprocess.run(["ps", "-eo", "pid=,stat=,args="], capture_output=True, text=True).stdout
    rows = (line.split(None, 2) for line in out.splitlines())
    return [" ".join(r) for r in rows if len(r) == 3 and not r[1].startswith("Z")
            and ("chromium" in r[2] or "chromedriver" in r[2])]


@pytest.fixture
def router_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def wait_for(predicate, timeout_s: float, every_s: float = 0.5):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every_s)
    return predicate()
