"""Hosts as network namespaces: the ip command, a star of hosts around a central one (each
link optionally shaped by ``tc ... tbf``), its byte counters, and processes started in a
namespace. Root only; every address is inside namespaces made here."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def _ns_read(ns: str, path: str) -> str:
    return subprocess.run(["ip", "netns", "exec", ns, "cat", path], check=True,
                          capture_output=True, text=True).stdout


class Star:
    """A central namespace and hosts 1..n, host i joined to it by a veth pair: the central
    end 10.210.<i>.1, the host's 10.210.<i>.2. With ``rate`` (tc's form: ``1gbit``) each
    end's egress is shaped by a token bucket, so each link carries at most that each way."""

    def __init__(self, n: int, rate: str = "") -> None:
        tag = f"{os.getpid() % 100000}"
        self.central = f"dino-c-{tag}"
        self.hosts = [f"dino-h{i}-{tag}" for i in range(1, n + 1)]
        self.rate = rate
        self._tag = tag

    def devices(self, i: int) -> tuple[str, str]:
        """The central end and the host's end of host i's link."""
        return f"dc{i}x{self._tag}", f"dh{i}x{self._tag}"

    @staticmethod
    def central_ip(i: int) -> str:
        return f"10.210.{i}.1"

    def __enter__(self) -> "Star":
        try:
            ip("netns", "add", self.central)
            ip("-n", self.central, "link", "set", "lo", "up")
            for i, host in enumerate(self.hosts, 1):
                central_end, host_end = self.devices(i)
                ip("netns", "add", host)
                ip("link", "add", central_end, "type", "veth", "peer", "name", host_end)
                ip("link", "set", central_end, "netns", self.central)
                ip("link", "set", host_end, "netns", host)
                ip("-n", self.central, "addr", "add", f"{self.central_ip(i)}/24", "dev", central_end)
                ip("-n", host, "addr", "add", f"10.210.{i}.2/24", "dev", host_end)
                for ns, dev in ((self.central, central_end), (host, host_end), (host, "lo")):
                    ip("-n", ns, "link", "set", dev, "up")
                    if self.rate and dev != "lo":
                        # A burst of 1 ms at the rate; packets wait up to 50 ms in the bucket.
                        subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev,
                                        "root", "tbf", "rate", self.rate, "burst", "256kb",
                                        "latency", "50ms"], check=True, capture_output=True)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *_exc) -> None:
        for ns in (self.central, *self.hosts):  # the veth pairs go with them
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)

    def _counter(self, i: int, name: str) -> int:
        central_end, _ = self.devices(i)
        return int(_ns_read(self.central, f"/sys/class/net/{central_end}/statistics/{name}"))

    def sent_down(self, i: int) -> int:
        """Bytes the central namespace has sent down host i's link, by its counter."""
        return self._counter(i, "tx_bytes")

    def sent_up(self, i: int) -> int:
        """Bytes host i has sent up its link to the central namespace."""
        return self._counter(i, "rx_bytes")

    def shaped(self, i: int) -> str:
        """tc's line for the qdisc of host i's central end."""
        central_end, _ = self.devices(i)
        return subprocess.run(["ip", "netns", "exec", self.central, "tc", "qdisc", "show", "dev",
                               central_end], capture_output=True, text=True).stdout.strip()


class Procs:
    """Processes started in a namespace, each in its own process group, output to files."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, ns: str, *args: str) -> subprocess.Popen:
        """``python ARGS`` in namespace ``ns``, its output in ``<logs>/<name>.log``."""
        out = (self.logs / f"{name}.log").open("w")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *args], cwd=ROOT,
                                env=env, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
        out.close()
        self.procs.append((name, proc))
        return proc

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text(errors="replace")

    def stop(self, *names: str) -> None:
        """SIGTERM (the last started first), then SIGKILL every group after 10 s: of the
        processes ``names`` (all of them without)."""
        chosen = [(n, p) for n, p in self.procs if not names or n in names]
        for _, proc in reversed(chosen):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for _, proc in reversed(chosen):
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for _, proc in chosen:
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # chromedriver and Chromium with it
            except ProcessLookupError:
                pass
            proc.wait()
        deadline = time.monotonic() + 10
        while self.left_behind() and time.monotonic() < deadline:
            time.sleep(0.2)

    def left_behind(self) -> list[str]:
        """Live processes of the groups started here (zombies are dead, awaiting a reaper)."""
        groups = {str(p.pid) for _, p in self.procs}
        out = subprocess.run(["ps", "-eo", "pgid=,stat=,args="], capture_output=True, text=True).stdout
        rows = (line.split(None, 2) for line in out.splitlines())
        return [" ".join(r) for r in rows if len(r) == 3 and r[0] in groups and not r[1].startswith("Z")]
