"""kill -9 of each service of a training `dino up`, one test each: the run goes on.

One run serves the module: each test kills one process and ends once the run is whole
again, which the next test checks before its own kill. Measured here, and written up in
docs/reliability.md: how long each takes to come back, what is lost, and whether the loss
is counted.
"""
import json
import signal
import threading
import time

import psutil
import pytest

from conftest import browser_descendants, credentials, dino, free_port, still_running, wait_for
from proto.keys import Keys
from proto.messages import ReplayStats, Weights, decode
from proto.transport import open_client

pytestmark = pytest.mark.slow

RUN = "faults"
SUPERVISED = ("router", "replay", "learner", "actor")  # dino up's processes, one actor
LOG_INTERVAL_S = 2
CHECKPOINT_INTERVAL_S = 5


class LiveRun:
    """A `dino up` in the background: its output, its metrics, its processes."""

    def __init__(self, tmp_path, router: str, *flags: str) -> None:
        self.dir = tmp_path / RUN
        self.metrics = self.dir / "metrics.jsonl"
        self.proc = dino("up", "--run", RUN, "--router", router, "--runs-dir", str(tmp_path),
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
        """The live process of service ``name`` (a killed one awaiting its reaper is not)."""
        for p in still_running(psutil.Process(self.proc.pid).children()):
            try:
                if f"cli {name}" in " ".join(p.cmdline()):
                    return p
            except psutil.Error:  # ended since
                pass
        raise LookupError(name)

    def pids(self) -> dict[str, int | None]:
        """Each supervised service's live process id, None where there is none."""
        found = {}
        for name in SUPERVISED:
            try:
                found[name] = self.service(name).pid
            except (LookupError, psutil.Error):
                found[name] = None
        return found

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=30)
        except Exception:
            self.proc.kill()


class Observer:
    """What a client of the run hears: the actors' tokens and the replay's stats as the
    learner, the weights as an actor."""

    def __init__(self, tmp_path, router: str) -> None:
        keys = Keys(RUN)
        self.tokens: list[tuple[float, str]] = []  # (monotonic time, sample kind)
        self.versions: list[int] = []
        self.stats: list[ReplayStats] = []
        self.stats_at = 0.0  # monotonic time of the newest stats
        self.sessions = [open_client(router, credentials=credentials(tmp_path, RUN, user))
                         for user in ("learner", "actor")]
        learner, actor = self.sessions
        learner.liveliness().declare_subscriber(
            keys.all_alive("actor"), lambda s: self.tokens.append((time.monotonic(), str(s.kind))))
        actor.declare_subscriber(keys.weights, self._on_weights)
        learner.declare_subscriber(keys.replay_stats, self._on_stats)

    def _on_weights(self, sample) -> None:
        self.versions.append(decode(sample.payload.to_bytes(), Weights).version)

    def _on_stats(self, sample) -> None:
        self.stats.append(decode(sample.payload.to_bytes(), ReplayStats))
        self.stats_at = time.monotonic()

    def token_times(self, kind: str, after: float) -> list[float]:
        return [t for t, k in self.tokens if t > after and kind in k]

    def close(self) -> None:
        for session in self.sessions:
            session.close()


class Stack:
    """The module's run, an observer of it, and the processes a test started with."""

    def __init__(self, run: LiveRun, heard: Observer) -> None:
        self.run, self.heard = run, heard
        self.pids: dict[str, int | None] = {}
        self.figures: dict[str, float] = {}

    def not_whole(self) -> str:
        """What keeps the run from being whole ('' when it is): every service running, the
        replay's stats flowing, the actor acting and the learner training."""
        missing = [name for name, pid in self.run.pids().items() if pid is None]
        if missing:
            return f"no process of {missing}"
        if time.monotonic() - self.heard.stats_at > 3:
            return "no replay stats in the last 3 s"
        rows = self.run.rows()
        if len(rows) < 2 or rows[-1]["time"] < time.time() - 3 * LOG_INTERVAL_S:
            return "no new metrics row"
        before, last = rows[-2:]
        if last["actors_alive"] != 1:
            return f"actors alive: {last['actors_alive']}"
        if not (last["env_steps"] > before["env_steps"] and last["updates"] > before["updates"]):
            return f"env steps or updates standing still: {before} then {last}"
        return ""

    def wait_whole(self, why: str) -> None:
        if wait_for(lambda: not self.not_whole(), 60, 0.5):
            return
        pytest.fail(f"the run is not whole {why}: {self.not_whole()}\n"
                    + "".join(self.run.lines[-12:]), pytrace=False)

    def others_unchanged(self, killed: str | None) -> None:
        """Every service but ``killed`` is the process it was when the test began."""
        now = self.run.pids()
        changed = {name: (pid, now[name]) for name, pid in self.pids.items()
                   if name != killed and now[name] != pid}
        assert not changed, f"services restarted besides {killed}: {changed}"


def _kill(proc: psutil.Process) -> float:
    proc.send_signal(signal.SIGKILL)
    return time.monotonic()


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("faults")
    router = f"tcp/127.0.0.1:{free_port()}"
    # The paper's smaller network: faults do not depend on it, and it trains fastest here.
    run = LiveRun(tmp_path, router, "--preset", "paper", "--log-interval-s", str(LOG_INTERVAL_S),
                  "--min-size", "300", "--snapshot-interval-s", "15",
                  "--checkpoint-interval-s", str(CHECKPOINT_INTERVAL_S))
    heard = None
    try:
        assert wait_for(lambda: any(r["updates"] > 100 for r in run.rows()), 150, 1), \
            "the run did not train:\n" + "".join(run.lines[-12:])
        heard = Observer(tmp_path, router)
        assert wait_for(lambda: heard.versions and heard.stats, 60, 0.1), \
            "no weights or stats heard"
        yield Stack(run, heard)
    finally:
        if heard is not None:
            heard.close()
        run.stop()


@pytest.fixture
def stack(live):
    """The run, whole when the test begins; whole again, and no service's traceback in its
    output, when it ends."""
    live.wait_whole("before the test")
    live.pids, live.figures = live.run.pids(), {}
    first_line = len(live.run.lines)
    yield live
    print("figures:", json.dumps({k: round(v, 2) for k, v in live.figures.items()}))
    live.wait_whole("after the test")
    # An error a service caught and logged, or one that ended it, shows in its output alone.
    said = "".join(live.run.lines[first_line:])
    assert "Traceback" not in said, said[-5000:]


def test_a_killed_actor_is_restarted_and_its_browser_goes(stack):
    run, heard = stack.run, stack.heard
    actor = run.service("actor")
    browser = browser_descendants(actor.pid)
    before = run.rows()[-1]
    killed_wall = time.time()
    killed = _kill(actor)
    gone = wait_for(lambda: heard.token_times("DELETE", killed), 5, 0.02)
    assert gone, "the actor's liveliness token stayed"
    stack.figures["actor token gone s"] = gone[0] - killed
    assert gone[0] - killed < 1.0
    back = wait_for(lambda: heard.token_times("PUT", killed), 20, 0.1)
    assert back, "the actor did not come back"
    stack.figures["actor back s"] = back[0] - killed
    assert back[0] - killed < 15
    assert run.service("actor").pid != actor.pid, "dino up did not start a new actor process"
    # The replay takes the new process's chunks as the id's new stream and stores on.
    stored = wait_for(lambda: [r for r in run.rows()
                               if r["actor_restarts"] > before["actor_restarts"]
                               and r["transitions"] > before["transitions"]], 30, 0.5)
    assert stored, f"the replay saw no new stream of the actor: {run.rows()[-1]}"
    assert stored[-1]["actor_restarts"] == before["actor_restarts"] + 1
    assert stored[-1]["replay_duplicated_chunks"] == before["replay_duplicated_chunks"]
    assert any(r["actors_alive"] == 0 for r in run.rows() if r["time"] > killed_wall), \
        "the learner never counted the actor gone"
    assert wait_for(lambda: not still_running(browser), 10, 0.2), \
        "the killed actor's browser lives on"
    stack.others_unchanged("actor")


def test_a_killed_learner_resumes_from_its_checkpoint_and_versions_go_on_upward(stack):
    run, heard = stack.run, stack.heard
    learner = run.service("learner")
    # A row older than two checkpoint intervals, for the resumed one to be held against.
    assert wait_for(lambda: any(r["time"] < time.time() - 2 * CHECKPOINT_INTERVAL_S
                                for r in run.rows()), 30, 0.2), "the learner writes no rows"
    start = len(heard.versions)
    before = max(heard.versions)
    rows = run.rows()
    killed_wall = time.time()
    killed = _kill(learner)
    assert wait_for(lambda: [v for v in heard.versions[start:] if v > before], 40, 0.2), \
        f"no new weights after the learner's restart; last {heard.versions[-5:]}"
    stack.figures["learner back s"] = time.monotonic() - killed
    versions = heard.versions[start - 1:]
    backwards = [i for i, (a, b) in enumerate(zip(versions, versions[1:])) if b <= a]
    assert not backwards, \
        f"a weights version went backwards: {versions[max(0, backwards[0] - 3):backwards[0] + 4]}"
    assert run.service("learner").pid != learner.pid
    resumed = wait_for(lambda: [r for r in run.rows() if r["time"] > killed_wall], 20, 0.2)
    assert resumed, "the restarted learner wrote no metrics row"
    first = resumed[0]
    # It counts on from its checkpoint (written every few seconds), not from zero: a row
    # this much older than the kill holds no more than the checkpoint.
    old = [r for r in rows if r["time"] < killed_wall - 2 * CHECKPOINT_INTERVAL_S][-1]
    assert first["updates"] >= old["updates"] > 0, (old["updates"], first["updates"])
    assert first["env_steps"] >= old["env_steps"] and first["episodes"] >= old["episodes"]
    assert first["weights_version"] > rows[-1]["weights_version"]
    stack.others_unchanged("learner")


def test_a_killed_replay_comes_back_from_its_snapshot_and_its_loss_is_counted(stack):
    run, heard = stack.run, stack.heard
    assert wait_for(lambda: (run.dir / "replay" / "0" / "replay.npz").is_file(), 30, 0.5), "no snapshot"
    old = heard.stats[-1].incarnation
    row = run.rows()[-1]
    replay = run.service("replay")
    killed = _kill(replay)
    after = wait_for(lambda: next((x for x in heard.stats if x.incarnation > old), None), 40, 0.1)
    assert after, "no stats of the restarted replay heard"
    stack.figures["replay back s"] = time.monotonic() - killed
    assert run.service("replay").pid != replay.pid
    assert after.inserted_at_start > 0 and after.size > 0, "the restarted replay started empty"
    told = wait_for(lambda: [r for r in run.rows()
                             if r["replay_restarts"] > row["replay_restarts"]], 20, 0.5)
    assert told, "the learner did not tell the replay's restart"
    assert told[-1]["replay_restarts"] == row["replay_restarts"] + 1
    # What it lost is what the old one had accepted beyond the snapshot the new one
    # started from, as this observer heard the same stats: equal within one second's
    # inserts (the learner's last stats of the old one may be a second older than ours).
    before = [x for x in heard.stats if x.incarnation == old]
    heard_lost = before[-1].inserted - after.inserted_at_start
    second = max(b.inserted - a.inserted for a, b in zip(before, before[1:]))
    lost = told[-1]["replay_lost_transitions"] - row["replay_lost_transitions"]
    stack.figures["transitions lost"] = lost
    assert 0 <= lost <= before[-1].inserted and abs(lost - max(0, heard_lost)) <= second, \
        (lost, heard_lost, second)
    # It came back with its snapshot and its log: at most the log's last second is lost
    # (and the actor sends that again: it was not acknowledged).
    assert lost <= second, (lost, second)
    # Training goes on from the new replay: its inserts, the learner's updates.
    base = told[-1]
    assert wait_for(lambda: [r for r in run.rows() if r["updates"] > base["updates"]
                             and r["transitions"] > base["transitions"]], 30, 0.5), \
        f"no inserts or updates after the replay's restart: {run.rows()[-1]}"
    stack.others_unchanged("replay")


def test_a_killed_router_is_restarted_and_every_service_reconnects(stack):
    run, heard = stack.run, stack.heard
    stats = heard.stats
    assert wait_for(lambda: stats[-1].actors.get("actor-0", {}).get("chunks", 0) > 3, 30, 0.2)
    s0 = dict(stats[-1].actors["actor-0"])
    router = run.service("router")
    killed = _kill(router)
    seen_before = len(stats)
    assert wait_for(lambda: len(stats) > seen_before + 2, 30, 0.1), \
        "no stats after the router came back"
    stack.figures["router, stats again s"] = time.monotonic() - killed
    assert run.service("router").pid != router.pid
    assert wait_for(lambda: stats[-1].actors["actor-0"]["chunks"] > s0["chunks"], 20, 0.2)
    s1 = stats[-1].actors["actor-0"]
    stack.others_unchanged("router")  # they reconnected by themselves
    # Every seq published since is stored: what the router lost the actor sent again.
    assert ((s1["chunks"] - s0["chunks"]) + (s1["lost"] - s0["lost"])
            == s1["last_seq"] - s0["last_seq"]), (s0, s1)
    stack.figures["chunks lost with the router"] = s1["lost"] - s0["lost"]
    stack.figures["chunks sent again"] = s1["recovered"] + s1["resent"] - s0["recovered"] - s0["resent"]
    assert s1["lost"] == s0["lost"] and s1["duplicated"] == s0["duplicated"], (s0, s1)


def _browser(actor: psutil.Process) -> psutil.Process | None:
    """The actor's live Chromium, not its helper processes."""
    for p in still_running(actor.children(recursive=True)):
        try:
            if p.name() == "chromium" and p.parent().name() != "chromium":
                return p
        except psutil.Error:
            pass
    return None


def test_a_killed_browser_is_relaunched_under_the_same_actor(stack):
    run = stack.run
    actor = run.service("actor")
    chrome = _browser(actor)
    assert chrome is not None, "no browser under the actor"
    before = run.rows()[-1]
    killed = _kill(chrome)
    relaunched = wait_for(lambda: (b := _browser(actor)) is not None and b.pid != chrome.pid,
                          15, 0.2)
    assert relaunched, "no new browser under the actor"
    assert wait_for(lambda: run.rows()[-1]["env_steps"] > before["env_steps"] + 200, 15, 0.2)
    stack.figures["chromium, playing again s"] = time.monotonic() - killed
    assert not still_running([chrome])
    assert run.rows()[-1]["actor_restarts"] == before["actor_restarts"], \
        "the actor's process was restarted, not its browser"
    stack.others_unchanged(None)
