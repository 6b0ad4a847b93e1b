"""kill -9 of each service of a training `dino up`, one after the other: the run goes on.

Measured here, and written up in docs/reliability.md: how long each takes to come back,
what is lost, and whether the loss is counted.
"""
import json
import signal
import threading
import time

import psutil
import pytest
import zenoh

from conftest import browser_descendants, credentials, dino, still_running, wait_for
from proto.keys import Keys
from proto.messages import ReplayStats, Weights, decode
from proto.transport import open_client

pytestmark = pytest.mark.slow


class LiveRun:
    """A `dino up` in the background: its output, its metrics, its processes."""

    def __init__(self, tmp_path, router: str, *flags: str) -> None:
        self.metrics = tmp_path / "faults" / "metrics.jsonl"
        self.proc = dino("up", "--run", "faults", "--router", router, "--runs-dir", str(tmp_path),
                         *flags)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    def rows(self) -> list[dict]:
        text = self.metrics.read_text() if self.metrics.exists() else ""
        return [json.loads(x) for x in text.splitlines() if x.strip()]

    def service(self, name: str) -> psutil.Process:
        for p in psutil.Process(self.proc.pid).children():
            if f"cli {name}" in " ".join(p.cmdline()):
                return p
        raise LookupError(name)

    def said(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    def stop(self) -> str:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=30)
        except Exception:
            self.proc.kill()
        return "".join(self.lines)


def _kill(proc: psutil.Process) -> float:
    proc.send_signal(signal.SIGKILL)
    return time.monotonic()


def test_kill_each_service_mid_run(tmp_path, router_endpoint):
    keys = Keys("faults")
    # The paper's smaller network: faults do not depend on it, and it trains fastest here.
    run = LiveRun(tmp_path, router_endpoint, "--preset", "paper", "--log-interval-s", "2", "--min-size", "300",
                  "--snapshot-interval-s", "15", "--checkpoint-interval-s", "5")
    tokens: list[tuple[float, str, str]] = []
    versions: list[int] = []
    stats: list[ReplayStats] = []
    figures = {}
    session = listener = None
    try:
        assert wait_for(lambda: any(r["updates"] > 100 for r in run.rows()), 150, 1), \
            "the run did not train"
        # What an observer may hear: the tokens and stats as the learner, weights as an actor.
        session = open_client(router_endpoint, credentials=credentials(tmp_path, "faults", "learner"))
        listener = open_client(router_endpoint, credentials=credentials(tmp_path, "faults", "actor"))
        session.liveliness().declare_subscriber(
            keys.all_alive("actor"),
            lambda s: tokens.append((time.monotonic(), str(s.kind), str(s.key_expr))))
        listener.declare_subscriber(
            keys.weights, lambda s: versions.append(decode(s.payload.to_bytes(), Weights).version))
        session.declare_subscriber(
            keys.replay_stats, lambda s: stats.append(decode(s.payload.to_bytes(), ReplayStats)))
        assert wait_for(lambda: versions and stats, 60, 0.1), "no weights or stats heard"

        # An actor: its token goes at once, it is back within 15 s, the log saw it gone,
        # and its browser does not outlive it.
        actor = run.service("actor")
        browser = browser_descendants(actor.pid)
        killed = _kill(actor)
        gone = wait_for(lambda: [t for t, kind, _ in tokens if t > killed and "DELETE" in kind], 5, 0.02)
        assert gone, "the actor's liveliness token stayed"
        figures["actor token gone s"] = gone[0] - killed
        assert gone[0] - killed < 1.0
        back = wait_for(lambda: [t for t, kind, _ in tokens if t > killed and "PUT" in kind], 20, 0.1)
        assert back, "the actor did not come back"
        figures["actor back s"] = back[0] - killed
        assert back[0] - killed < 15
        assert wait_for(lambda: run.said("actor-0 exited with status -9; restart 1"), 5, 0.1)
        assert any(r["actors_alive"] == 0 for r in run.rows() if r["time"] > time.time() - 30)
        assert wait_for(lambda: not still_running(browser), 10, 0.2), "the killed actor's browser lives on"

        # The learner: back from its checkpoint, versions go on upward.
        before = max(versions)
        killed = _kill(run.service("learner"))
        assert wait_for(lambda: [v for v in versions[-5:] if v > before], 40, 0.2), \
            f"no new weights after the learner's restart; last {versions[-5:]}"
        figures["learner back s"] = time.monotonic() - killed
        backwards = [i for i, (a, b) in enumerate(zip(versions, versions[1:])) if b <= a]
        assert not backwards, f"a weights version went backwards: {versions[max(0, backwards[0] - 3):backwards[0] + 4]}"
        # Its first weights go out before its start-up line, which reaches us through dino up's
        # pipe: under load (CI, both cores busy) once more than 5 s later.
        assert wait_for(lambda: run.said("learner resumed"), 20, 0.1), \
            "no 'learner resumed' in the run's last lines:\n" + "".join(run.lines[-12:])

        # The replay: back from its snapshot; what it lost is counted, the learner says so.
        assert wait_for(lambda: (tmp_path / "faults" / "replay" / "replay.npz").is_file(), 30, 0.5)
        old = stats[-1].incarnation
        killed = _kill(run.service("replay"))
        assert wait_for(lambda: run.said("no replay answers"), 15, 0.2)
        assert wait_for(lambda: run.said("the replay answers again"), 40, 0.2)
        figures["replay back s"] = time.monotonic() - killed
        told = wait_for(lambda: [r for r in run.rows() if r["replay_restarts"] > 0], 20, 0.5)
        assert told, "the learner did not tell the replay's restart"
        assert told[-1]["replay_restarts"] == 1
        # What it lost is what the old one had accepted beyond the snapshot the new one
        # started from, as this observer heard the same stats: equal within one second's
        # inserts (the learner's last stats of the old one may be a second older than ours).
        before = [x for x in stats if x.incarnation == old]
        after = wait_for(lambda: next((x for x in stats if x.incarnation > old), None), 10, 0.1)
        assert after, "no stats of the restarted replay heard"
        heard = before[-1].inserted - after.inserted_at_start
        second = max(b.inserted - a.inserted for a, b in zip(before, before[1:]))
        lost = told[-1]["replay_lost_transitions"]
        figures["transitions lost"] = lost
        assert 0 <= lost <= before[-1].inserted and abs(lost - max(0, heard)) <= second, (lost, heard, second)

        # The router: every service reconnects by itself; chunks lost are counted by seq.
        assert wait_for(lambda: stats[-1].actors.get("actor-0", {}).get("chunks", 0) > 3, 30, 0.2)
        s0 = dict(stats[-1].actors["actor-0"])
        killed = _kill(run.service("router"))
        seen_before = len(stats)
        assert wait_for(lambda: len(stats) > seen_before + 2, 30, 0.1), "no stats after the router came back"
        figures["router, stats again s"] = time.monotonic() - killed
        assert wait_for(lambda: stats[-1].actors["actor-0"]["chunks"] > s0["chunks"], 20, 0.2)
        s1 = stats[-1].actors["actor-0"]
        if s1["incarnation"] == s0["incarnation"]:
            # Every seq published since is either stored or counted lost (or late).
            assert (s1["chunks"] - s0["chunks"]) + (s1["lost"] - s0["lost"]) == s1["last_seq"] - s0["last_seq"]
        figures["chunks lost with the router"] = s1["lost"] - s0["lost"]

        # Chromium under the actor: relaunched, playing again within 10 s.
        actor = run.service("actor")
        chrome = next(p for p in actor.children(recursive=True)  # the browser, not its helpers
                      if p.name() == "chromium" and p.parent().name() != "chromium")
        steps = run.rows()[-1]["env_steps"]
        killed = _kill(chrome)
        assert wait_for(lambda: run.said("relaunch") or run.said("browser was restarted"), 15, 0.2)
        assert wait_for(lambda: run.rows()[-1]["env_steps"] > steps + 200, 15, 0.2)
        figures["chromium, playing again s"] = time.monotonic() - killed
    finally:
        for client in (session, listener):
            if client is not None:
                client.close()
        out = run.stop()
        print("figures:", json.dumps({k: round(v, 2) for k, v in figures.items()}))
    assert "Traceback" not in out.split("stopping every service")[0], out[-5000:]
