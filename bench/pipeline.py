"""``dino bench pipeline``: env steps/s of N actors and the learner's updates/s in the whole
distributed system, against the same work done in one place, measured in the same run.

solo       N processes at once, each the actor's loop with nothing published: ChromeDinoEnv
           (actor.env) stepped by the actor's EpsilonGreedy chooser (actor.service; epsilon
           0.1 as an actor starts) over the learner's default network (dueling) with its
           initial weights; steps/s summed over the N.
baseline   the same N loops beside a plain in-process learner loop (random batches from a
           full local replay table of TABLE_CAPACITY, the learner's default network, batch
           and threads) training flat out: the same work as the distributed system, in one
           place. Each loop of solo and baseline runs in a session of its own, as each
           service does.
processes  `dino router`, `dino replay` (rate limiting off: --samples-per-insert 0; the
           baseline table's capacity), `dino learner` (training) and N `dino actor`
           processes on this machine; env steps/s from the learner's metrics.jsonl over
           spans of --seconds, after a warm-up that lasts until the learner trains and the
           replay's ring has been written through once, as the baseline's table was before
           it was measured ("distributed" in the JSON line). The first write to each page of
           a ring costs a page fault: while a 50,000 ring filled, inserting a chunk took 2.0
           ms of the replay's CPU instead of 0.55 (docs/benchmarks.md, "Pipeline").
no_training  the same, but the replay never serves a batch, so the learner takes no
           gradient step: what publishing, routing and inserting cost the actors alone.
pinned     baseline and processes, each side held to the same CPUs in both layouts: the
           learner on the first CPU, the actors (their browsers too) on the others. Of the
           two services only the distributed system has, the replay runs on the learner's
           CPU and the router on any: most of the replay's work, drawing and gathering
           batches, is what the baseline's learner does on its own CPU; beside the actors
           it took their env steps for the learner's sampling (docs/benchmarks.md,
           "Pipeline"). --pairs distributed runs, each between two baseline runs
           (baseline, processes, baseline, ... baseline), and compared with the mean of the
           two: a machine whose speed drifts over minutes (these VMs' do) would otherwise
           count its drift between a baseline and the run after it as distribution.
           Unpinned (--unpinned), the kernel splits the cores between learning and acting
           differently in the two layouts (autogroup shares them by session, and the
           layouts have different sessions), and each ratio alone measures that split as
           much as distribution.
shipped    the replay's defaults (the rate limiter at 2 samples per insert; the default
           capacity, still filling while measured), as `dino up` runs: env steps/s, updates/s
           and the samples per insert achieved.
compose    the same stack through docker compose (--scale actor=N), with --compose; the
           images must build (docker/local-context.sh --wheel where no PyTorch index is
           reachable) and an engine must answer (DOCKER_HOST; else podman's API is started).

Each figure is the median of --rounds spans (of every run's, for the pinned layouts). The
target is ``keeps_of_baseline``: the median over the pinned distributed runs of each one's
figure over its two baselines' (sandwiched()), env steps/s and updates/s both >= 0.9 (each
run's in ``keeps_of_baseline_per_pair``).
The final line is JSON.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from proto.access import USERS, actor_user, ensure_secrets, secrets_dir
from replay.storage import FrameRing

from .common import emit, free_endpoint, median, spawn, stop

ROOT = Path(__file__).resolve().parent.parent
EPSILON = 0.1  # the learner's epsilon_start: what actors use at the start of a run
NEVER = 10**9  # a replay min size no run reaches: no batch is ever served
# The replay capacity of both layouts' learners: the baseline's table and the distributed
# replay (small enough to fill in the warm-up).
TABLE_CAPACITY = 6000
# The learner's log interval: each window costs it a metrics row, TensorBoard scalars and a
# heap trim, so no shorter than the spans (10 s by default) need; dino up logs every 10 s.
LOG_INTERVAL_S = "5"


# --- solo: the actor's loop, publishing nothing ---------------------------------------------

def role_cpus(pinned: bool) -> dict[str, set[int] | None]:
    """The CPUs of each side: with ``pinned`` (and 2 CPUs or more) the learner's the first,
    the replay's the learner's (the module's docstring, "pinned", says why), the actors'
    the others; else any. The router has none: it runs anywhere."""
    cpus = sorted(os.sched_getaffinity(0))
    if not pinned or len(cpus) < 2:
        return {"learner": None, "replay": None, "actor": None}
    return {"learner": {cpus[0]}, "replay": {cpus[0]}, "actor": set(cpus[1:])}


def _place(cpus: set[int] | None) -> None:
    """Start a session of its own, as `dino up` and spawn() start each service: with the
    kernel's autogroup scheduling (Debian's default) the cores are shared fairly between
    sessions, then between the threads within one. The baseline's loops must be shared out
    as the distributed services are, or the comparison measures the scheduler. With
    ``cpus``, run only on those (before the browser starts: it inherits them)."""
    os.setsid()
    if cpus is not None:
        os.sched_setaffinity(0, cpus)


def _solo_worker(seed: int, rounds: int, seconds: float, cpus, barrier, results) -> None:
    _place(cpus)  # with its browser, as an actor service's browser is in its session
    import numpy as np
    import torch

    from actor.env import ChromeDinoEnv
    from actor.service import EpsilonGreedy
    from learner.settings import LearnerSettings

    torch.set_num_threads(1)
    env = ChromeDinoEnv()
    # The network the distributed actors act with: the learner's (dueling by default).
    policy = EpsilonGreedy(int(env.action_space.n), EPSILON, np.random.default_rng(seed),
                           dueling=LearnerSettings().dueling)
    try:
        obs, _ = env.reset(seed=seed)
        for r in range(rounds):
            barrier.wait(timeout=300)
            n, episodes, start = 0, 0, time.perf_counter()
            while True:
                obs, _, terminated, truncated, _ = env.step(policy.act(obs))
                n += 1
                if terminated or truncated:
                    obs, _ = env.reset()
                    episodes += 1
                if n % 8 == 0 and time.perf_counter() - start >= seconds:
                    break
            results.put(("steps", r, (n / (time.perf_counter() - start), n, episodes)))
    finally:
        env.close()


def baseline_table():
    """The baseline learner's Table: TABLE_CAPACITY, every slot of its ring written once (what
    the distributed replay's ``fill`` waits for)."""
    from .common import random_table

    return random_table(TABLE_CAPACITY, -(-FrameRing.slots_for(TABLE_CAPACITY) // 32))


def _learner_worker(rounds: int, seconds: float, cpus, barrier, results) -> None:
    """The plain learner loop (bench learner's), training flat out beside the solo actors."""
    _place(cpus)
    import numpy as np

    from learner.settings import LearnerSettings
    from learner.trainer import Trainer, configure_torch

    settings = LearnerSettings(device="cpu")
    table = baseline_table()
    configure_torch(settings)
    trainer, rng = Trainer(settings), np.random.default_rng(0)
    for r in range(rounds):
        barrier.wait(timeout=300)
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            trainer.step(table.sample(settings.batch_size, rng, settings.n_step))
            n += 1
        results.put(("updates", r, n / (time.perf_counter() - start)))


def solo(n: int, rounds: int, seconds: float, learner: bool = False,
         pinned: bool = False) -> tuple[list[float], list[float], list[float]]:
    """Summed steps/s of ``n`` actor loops running at once, one value per round; with
    ``learner``, beside a plain learner loop training flat out, its updates/s; and the env
    steps per episode ended in each round (per_episode())."""
    ctx = mp.get_context("spawn")
    results, barrier = ctx.Queue(), ctx.Barrier(n + learner)
    cpus = role_cpus(pinned)
    procs = [ctx.Process(target=_solo_worker,
                         args=(1 + i, rounds, seconds, cpus["actor"], barrier, results),
                         daemon=True) for i in range(n)]
    if learner:
        procs.append(ctx.Process(target=_learner_worker,
                                 args=(rounds, seconds, cpus["learner"], barrier, results),
                                 daemon=True))
    for p in procs:
        p.start()
    try:
        per_round, updates = [0.0] * rounds, [0.0] * rounds
        steps_episodes = [[0, 0] for _ in range(rounds)]
        for _ in range(len(procs) * rounds):
            kind, r, value = results.get(timeout=300 + 2 * seconds)
            if kind == "updates":
                updates[r] = value
            else:
                rate, steps, episodes = value
                per_round[r] += rate
                steps_episodes[r][0] += steps
                steps_episodes[r][1] += episodes
        return per_round, updates, [per_episode(*se) for se in steps_episodes]
    finally:
        for p in procs:
            p.join(timeout=30)
            if p.is_alive():
                p.kill()


def per_episode(steps: int, episodes: int) -> float:
    """Env steps per episode ended: a reset is a round trip to the page of its own, so the
    layouts step alike only where their policies end episodes about as often. The steps of
    a span over the episodes it ended (its steps when none ended)."""
    return round(steps / max(episodes, 1), 1)


def sandwiched(baselines: list[float], distributed: list[float]) -> list[float]:
    """Each distributed run's figure over the mean of the baseline runs just before and just
    after it, for runs made in the order baseline, distributed, baseline, ... baseline (one
    baseline more than distributed runs): a drift of the machine's speed that is steady over
    the three runs cancels."""
    if len(baselines) != len(distributed) + 1:
        raise ValueError(f"{len(distributed)} distributed runs need {len(distributed) + 1} "
                         f"baselines around them, not {len(baselines)}")
    return [round(d / ((before + after) / 2), 3)
            for d, before, after in zip(distributed, baselines, baselines[1:]) if before + after]


def _as_measured(run: tuple[list[float], list[float], list[float]]) -> tuple[list[float], ...]:
    """A solo() run in measure()'s shape: no samples per insert or batch waits."""
    steps, updates, lengths = run
    return steps, updates, [], [], lengths


# --- the distributed system: metrics.jsonl rows -> env steps/s over spans -------------------

def _rows(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip().startswith("{")]


class MetricsTail:
    """The rows of a growing metrics.jsonl, each line parsed once: the benchmark reads
    twice a second, and parsing the whole file each time would cost the CPU it measures."""

    def __init__(self, path: Path) -> None:
        self._path, self._offset, self._rows = path, 0, []

    def __call__(self) -> list[dict]:
        if self._path.exists():
            with self._path.open("rb") as f:
                f.seek(self._offset)
                text = f.read()
            whole = text[:text.rfind(b"\n") + 1]  # a line still being written waits
            self._offset += len(whole)
            self._rows += _rows(whole.decode())
        return self._rows


def measure(rows, n: int, rounds: int, seconds: float, warmup_timeout_s: float,
            alive=lambda: True, training: bool = True,
            fill: int = 0) -> tuple[list[float], ...]:
    """Env steps/s, the learner's updates/s, samples per insert, the share of the time
    the learner waited for batches and env steps per episode (per_episode()), over
    ``rounds`` consecutive spans of ``seconds``, from the metrics rows ``rows()`` returns.

    The first span starts once ``n`` actors are alive, steps grow, the replay has inserted
    ``fill`` transitions and (``training``) the learner trains, or ``warmup_timeout_s`` has
    passed; rows carry the learner's own clock.
    """
    deadline = time.monotonic() + warmup_timeout_s
    start = None
    while start is None:
        if not alive():
            raise RuntimeError("a service of the stack exited during warm-up")
        up = [r for r in rows() if r.get("actors_alive") == n and r.get("env_steps", 0) > 0]
        ready = up and (not training or up[-1].get("updates", 0) > 0) \
            and up[-1].get("transitions", 0) >= fill
        if up and (ready or time.monotonic() > deadline):
            start = up[-1]
        elif time.monotonic() > deadline + 120:
            raise RuntimeError(f"{n} actor(s) never stepped; last rows: {rows()[-2:]}")
        else:
            time.sleep(0.5)
    rates, updates, ratios, waits, lengths = [], [], [], [], []
    while len(rates) < rounds:
        time.sleep(0.5)
        if not alive():
            raise RuntimeError("a service of the stack exited")
        later = [r for r in rows() if r["time"] >= start["time"] + seconds]
        if later:
            end = later[0]
            span = end["time"] - start["time"]
            rates.append((end["env_steps"] - start["env_steps"]) / span)
            updates.append((end.get("updates", 0) - start.get("updates", 0)) / span)
            inserted = end.get("transitions", 0) - start.get("transitions", 0)
            sampled = end.get("replay_sampled", 0) - start.get("replay_sampled", 0)
            ratios.append(sampled / inserted if inserted > 0 else 0.0)
            waits.append((end.get("batch_wait_s", 0) - start.get("batch_wait_s", 0)) / span)
            lengths.append(per_episode(end["env_steps"] - start["env_steps"],
                                       end.get("episodes", 0) - start.get("episodes", 0)))
            start = end
    return rates, updates, ratios, waits, lengths


def processes(n: int, rounds: int, seconds: float, warmup_timeout_s: float,
              training: bool = True, shipped: bool = False,
              pinned: bool = False) -> tuple[list[float], ...]:
    """Env steps/s, updates/s, samples per insert, batch waits and steps per episode of
    spans (measure()).
    ``training=False``: the replay never holds enough to serve a batch (its min size is out
    of reach), so the learner takes no gradient step: the pipeline's cost alone.
    ``shipped``: the replay's default rate limiter, as `dino up` runs it (else off, the
    learner free-running). ``pinned``: the learner, the replay and the actors on the CPUs
    of role_cpus. Not shipped, the replay keeps the baseline table's capacity,
    and the spans start once its ring is full."""
    cpus = role_cpus(pinned)
    router, run = free_endpoint(), f"bench-pipeline-{n}"
    with tempfile.TemporaryDirectory(prefix="dino-bench-") as runs:
        common = ["--router", router, "--run", run]
        idle = [] if training else ["--min-size", str(NEVER)]
        # Frames are written to every slot once: transitions are fewer than frames.
        fill = 0 if shipped else FrameRing.slots_for(TABLE_CAPACITY)
        replay_flags = [] if shipped else ["--samples-per-insert", "0",
                                           "--capacity", str(TABLE_CAPACITY)]
        # Authenticated, with the router's access control, as dino up runs them.
        secrets = secrets_dir(runs, run)
        ensure_secrets(secrets, [f"bench-{i}" for i in range(n)])
        procs = [spawn("router", "--listen", router, "--run", run, "--users", str(secrets / USERS)),
                 spawn("replay", *common, "--runs-dir", runs, *replay_flags,
                       "--snapshot-interval-s", "0", *idle, "--credentials", str(secrets / "replay"),
                       cpus=cpus["replay"]),
                 spawn("learner", *common, "--runs-dir", runs, "--log-interval-s", LOG_INTERVAL_S,
                       "--credentials", str(secrets / "learner"), cpus=cpus["learner"])]
        procs += [spawn("actor", *common, "--id", f"bench-{i}",
                        "--credentials", str(secrets / actor_user(f"bench-{i}")),
                        cpus=cpus["actor"]) for i in range(n)]
        metrics = Path(runs) / run / "metrics.jsonl"
        try:
            return measure(MetricsTail(metrics), n, rounds, seconds, warmup_timeout_s,
                           alive=lambda: all(p.poll() is None for p in procs), training=training,
                           fill=fill)
        finally:
            stop(*reversed(procs))


def pinned_in_turn(n: int, pairs: int, rounds: int, seconds: float,
                   warmup_timeout_s: float) -> tuple[list[tuple], list[tuple]]:
    """``pairs`` pinned distributed runs, each between two pinned baseline runs
    (sandwiched()): the baseline runs, then the distributed ones."""
    def baseline() -> tuple[list[float], ...]:
        return _as_measured(solo(n, rounds, seconds, learner=True, pinned=True))

    base_runs, dist_runs = [baseline()], []
    for _ in range(pairs):
        dist_runs.append(processes(n, rounds, seconds, warmup_timeout_s, pinned=True))
        base_runs.append(baseline())
    return base_runs, dist_runs


# --- the compose stack -----------------------------------------------------------------------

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


def compose_stack(c: Compose, n: int, rounds: int, seconds: float,
                  warmup_timeout_s: float) -> tuple[list[float], ...]:
    c("up", "-d", "--no-build", "--scale", f"actor={n}")
    try:
        path = f"/data/runs/{c.env['DINO_RUN']}/metrics.jsonl"
        return measure(lambda: _rows(c("exec", "-T", "learner", "cat", path, check=False)), n,
                       rounds, seconds, warmup_timeout_s)
    finally:
        c("down", "-v", "--timeout", "15", check=False)


# --- the benchmark ---------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench pipeline", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--actors", default="1,2,4", help="actor counts, comma-separated")
    parser.add_argument("--rounds", type=int, default=3, help="spans measured per figure")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of one span")
    parser.add_argument("--warmup-timeout-s", type=float, default=60.0,
                        help="longest wait for the learner to start training before measuring")
    parser.add_argument("--pairs", type=int, default=3,
                        help="pinned distributed runs, each between two baseline runs: the "
                             "target is the median of each one's ratio to the two")
    parser.add_argument("--unpinned", action="store_true",
                        help="measure both layouts unpinned too (the kernel's own split)")
    parser.add_argument("--compose", action="store_true", help="measure the compose stack too")
    args = parser.parse_args(argv)
    counts = [int(a) for a in args.actors.split(",")]

    compose = None
    if args.compose:
        compose = Compose()
        print("bench pipeline: building the images (cached after the first time)", file=sys.stderr)
        compose.build()
    kinds = ("solo", "baseline_pinned", "processes_pinned", "baseline", "processes",
             "no_training", "shipped", "compose")
    steps: dict[str, dict] = {k: {} for k in kinds}
    updates: dict[str, dict] = {k: {} for k in kinds}
    ratio: dict[str, dict] = {k: {} for k in kinds}
    wait: dict[str, dict] = {k: {} for k in kinds}
    length: dict[str, dict] = {k: {} for k in kinds}
    pair_keeps: dict[str, dict] = {"env_steps": {}, "updates": {}}
    try:
        for n in counts:
            r, s, w = args.rounds, args.seconds, args.warmup_timeout_s
            runs = {"solo": _as_measured(solo(n, r, s))}
            base_runs, dist_runs = pinned_in_turn(n, args.pairs, r, s, w)
            for kind, kind_runs in (("baseline_pinned", base_runs), ("processes_pinned", dist_runs)):
                runs[kind] = tuple(sum((list(run[j]) for run in kind_runs), [])
                                   for j in range(len(kind_runs[0])))
            for j, figure in enumerate(("env_steps", "updates")):
                pair_keeps[figure][str(n)] = sandwiched([median(b[j]) for b in base_runs],
                                                        [median(d[j]) for d in dist_runs])
            if args.unpinned:
                runs["baseline"] = _as_measured(solo(n, r, s, learner=True))
                runs["processes"] = processes(n, r, s, w)
            runs["no_training"] = processes(n, r, s, w, training=False)
            runs["shipped"] = processes(n, r, s, w, shipped=True)
            if compose is not None:
                runs["compose"] = compose_stack(compose, n, r, s, w)
            for kind, (rates, kind_updates, kind_ratios, kind_waits, kind_lengths) in runs.items():
                steps[kind][str(n)] = median(rates)
                if any(kind_updates):
                    updates[kind][str(n)] = median(kind_updates)
                if kind_ratios:
                    ratio[kind][str(n)] = median(kind_ratios)
                if kind_waits:
                    wait[kind][str(n)] = median(kind_waits)
                length[kind][str(n)] = median(kind_lengths)
            print(f"bench pipeline: {n} actor(s): " + ", ".join(
                f"{k} {median(v):.1f} steps/s {[round(x, 1) for x in v]}"
                + (f" ({median(u):.1f} updates/s)" if any(u) else "")
                for k, (v, u, *_) in runs.items()) + f"; pinned pairs keep {pair_keeps}",
                file=sys.stderr)
    finally:
        if compose is not None:
            compose.close()

    def share(of: dict, kind: str, base: str) -> dict:
        return {n: round(v / of[base][n], 3) for n, v in of[kind].items() if of[base].get(n)}

    emit({"bench": "pipeline", "unit": "env steps/s, all actors together; updates/s of the learner",
          "rounds": args.rounds, "seconds": args.seconds, "epsilon": EPSILON,
          "env_steps_per_s": {k: v or None for k, v in steps.items()},
          "updates_per_s": {k: v or None for k, v in updates.items()},
          "samples_per_insert": {k: v or None for k, v in ratio.items()},
          # The share of the time the distributed learner waited for a batch: near 0, its
          # gradient steps (its CPU) bound its updates; else batches or the limiter did.
          "learner_batch_wait_fraction": {k: v or None for k, v in wait.items()},
          # Env steps per episode ended: the policies of the layouts differ (the distributed
          # actors' weights are the learner's, changing), and so may their resets per step.
          "env_steps_per_episode": {k: v or None for k, v in length.items()},
          # The target: the distributed system keeps >= 90% of the same work done in one
          # place on the same machine, env steps and updates both, each side on the same CPUs.
          "keeps_of_baseline": {f: {n: median(v) for n, v in per_n.items()}
                                for f, per_n in pair_keeps.items()},
          "keeps_of_baseline_per_pair": pair_keeps,
          "keeps_of_baseline_unpinned": {"env_steps": share(steps, "processes", "baseline"),
                                         "updates": share(updates, "processes", "baseline")},
          "pinned_cpus": {k: sorted(v) for k, v in role_cpus(True).items() if v},
          "keeps_of_solo_actors": {k: share(steps, k, "solo")
                                   for k in ("processes", "no_training", "compose") if steps[k]},
          "target_keeps": 0.9})
    return 0


if __name__ == "__main__":
    sys.exit(main())
