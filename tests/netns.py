"""Hosts as network namespaces: the ip command, and processes started in a namespace."""
import os
import signal
import subprocess
import sys
import time

from conftest import ROOT, wait_for


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


class Star:
    """A central namespace and hosts 1..n, host i joined to it by a veth pair: the central
    end 10.210.<i>.1, the host's 10.210.<i>.2 (only inside the namespaces made here)."""

    def __init__(self, n: int) -> None:
        tag = f"{os.getpid() % 100000}"
        self.central = f"dino-c-{tag}"
        self.hosts = [f"dino-h{i}-{tag}" for i in range(1, n + 1)]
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
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *_exc) -> None:
        for ns in (self.central, *self.hosts):  # the veth pairs go with them
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)

    def sent_down(self, i: int) -> int:
        """Bytes the central namespace has sent down host i's link, by its counter."""
        central_end, _ = self.devices(i)
        out = subprocess.run(["ip", "netns", "exec", self.central, "cat",
                              f"/sys/class/net/{central_end}/statistics/tx_bytes"],
                             check=True, capture_output=True, text=True)
        return int(out.stdout)


class Procs:
    """Processes started in a namespace, each in its own process group, output to files."""

    def __init__(self, logs) -> None:
        self.logs = logs
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, name: str, ns: str, *args: str) -> subprocess.Popen:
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

    def stop(self) -> None:
        """SIGTERM (actors first, router last), then SIGKILL every group after 10 s."""
        for _, proc in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for _, proc in reversed(self.procs):
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for _, proc in self.procs:
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # chromedriver and Chromium with it
            except ProcessLookupError:
                pass
            proc.wait()
        wait_for(lambda: not self.left_behind(), timeout_s=10, every_s=0.2)

    def left_behind(self) -> list[str]:
        """Live processes of the groups started here (zombies are dead, awaiting a reaper)."""
        groups = {str(p.pid) for _, p in self.procs}
        out = subprocess.run(["ps", "-eo", "pgid=,stat=,args="], capture_output=True, text=True).stdout
        rows = (line.split(None, 2) for line in out.splitlines())
        return [" ".join(r) for r in rows if len(r) == 3 and r[0] in groups and not r[1].startswith("Z")]
