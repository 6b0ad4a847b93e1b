"""What the learner hears from the actors and the replay, kept for its log."""
from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import Counter, deque
from typing import NamedTuple

import zenoh

from proto.keys import Keys
from proto.messages import ActorStatus, Episode, ReplayStats
from proto.rejections import Rejections, defended

log = logging.getLogger("learner")


class _ActorCount:
    """An actor id's env steps across its incarnations (its process restarts), and those
    its ended incarnations had not yet published (their unsent tails, lost)."""

    def __init__(self, incarnation: int = -1, earlier: int = 0, last: int = 0,
                 unsent_lost: int = 0, unsent: int = 0) -> None:
        self.incarnation = incarnation
        self.earlier = earlier  # steps of the id's earlier incarnations
        self.last = last  # steps reported by its current incarnation
        self.unsent_lost = unsent_lost  # steps the earlier ones played and never published
        self.unsent = unsent  # steps of the current one not yet published, as last reported

    def report(self, incarnation: int, env_steps: int, unsent: int = 0) -> None:
        if incarnation < self.incarnation:
            return  # a departed process's last status, arriving late
        if incarnation > self.incarnation:
            self.earlier, self.incarnation = self.earlier + self.last, incarnation
            self.unsent_lost += self.unsent
        self.last, self.unsent = env_steps, unsent

    @property
    def total(self) -> int:
        return self.earlier + self.last

    def carried(self) -> list[int]:
        return [self.incarnation, self.earlier, self.last, self.unsent_lost, self.unsent]


class _ReplayCounters:
    """The replay's cumulative inserted and sampled counters across its restarts.

    Each replay process has an incarnation of its own and counts on from its snapshot's
    values (``inserted_at_start``): what its predecessor accepted after those is lost,
    and counted so.
    """

    def __init__(self, carried: dict | None = None) -> None:
        carried = carried or {}
        self.lost = carried.get("lost", 0)  # transitions accepted, then lost with a replay restart
        self.restarts = carried.get("restarts", 0)
        self.sampled_before = carried.get("sampled_before", 0)
        self.incarnation = carried.get("incarnation", 0)  # 0: none heard yet
        last = carried.get("last")
        self.last: tuple[int, int] | None = tuple(last) if last else None  # (inserted, sampled)

    def update(self, stats: ReplayStats) -> bool | None:
        """Takes the replay's stats: True when they come from a restarted replay, None when
        from a departed one (late), False otherwise."""
        if stats.incarnation < self.incarnation:
            return None
        restarted = stats.incarnation > self.incarnation and self.incarnation > 0
        if restarted and self.last is not None:
            # Never negative: a learner that was down too missed what the old one accepted.
            self.lost += max(0, self.last[0] - stats.inserted_at_start)
            self.sampled_before += max(0, self.last[1] - stats.sampled_at_start)
        self.restarts += restarted
        self.incarnation = stats.incarnation
        self.last = (stats.inserted, stats.sampled)
        return restarted

    @property
    def inserted(self) -> int:
        return (self.last[0] if self.last else 0) + self.lost

    @property
    def sampled(self) -> int:
        return (self.last[1] if self.last else 0) + self.sampled_before

    def carried(self) -> dict:
        return {"lost": self.lost, "restarts": self.restarts, "sampled_before": self.sampled_before,
                "incarnation": self.incarnation, "last": list(self.last) if self.last else None}


SHARD_FRESH_S = 3.0  # a shard unheard for this long (stats come at 1 Hz) is taken as down


@dataclasses.dataclass
class _Shard:
    counters: "_ReplayCounters"
    stats: ReplayStats | None = None
    heard: float = 0.0  # time.monotonic() of its newest stats


class _Totals(NamedTuple):
    inserted: int
    sampled: int
    lost: int
    restarts: int


def _merged(stats: list[ReplayStats]) -> ReplayStats:
    """Shards' stats as one: numbers summed, counts summed per key, each shard's actors."""
    values = {}
    for f in dataclasses.fields(ReplayStats):
        parts = [getattr(m, f.name) for m in stats]
        if f.name == "actors":  # an actor's chunks go to one shard
            values[f.name] = {a: v for p in parts for a, v in p.items()}
        elif isinstance(parts[0], dict):
            values[f.name] = dict(sum(map(Counter, parts), Counter()))
        else:
            values[f.name] = sum(parts)
    return ReplayStats(**values)


class FleetCounters:
    """Counters of the fleet as the learner hears it: actor statuses, episodes, replay stats,
    liveness; a checkpoint keeps them (``carried``) under ``"fleet"``."""

    def __init__(self, carried: dict | None = None) -> None:
        carried = carried or {}
        self.rejections = Rejections("learner")
        self.counts = {a: _ActorCount(*c) for a, c in carried.get("actors", {}).items()}
        # Checkpoints written before incarnations kept one total per actor id.
        for a, total in carried.get("actor_env_steps", {}).items():
            self.counts[a] = _ActorCount(earlier=total)
        self.statuses: dict[str, ActorStatus] = {}
        self.alive: set[str] = set()
        self.episodes = carried.get("episodes", 0)
        self.score_max = carried.get("score_max", 0)
        self.recent_scores: deque[int] = deque(carried.get("recent_scores", []), maxlen=10)
        self.new_episodes: list[dict] = []  # not yet written to episodes.jsonl
        # Per replay shard: its newest stats, its counters across its restarts, when heard.
        self.shards: dict[int, _Shard] = {int(i): _Shard(_ReplayCounters(c)) for i, c in
                                          carried.get("replays", {}).items()}
        if "replay" in carried:  # a checkpoint of before the shards: shard 0's
            self.shards[0] = _Shard(_ReplayCounters(carried["replay"]))
        self._lock = threading.Lock()

    @property
    def replay(self) -> ReplayStats | None:
        """Every shard's newest stats as one (sizes and counters summed, actors joined);
        None until one is heard. The caller holds the lock."""
        heard = [sh.stats for _, sh in sorted(self.shards.items()) if sh.stats is not None]
        return _merged(heard) if heard else None

    @property
    def replay_counters(self) -> "_Totals":
        """Every shard's counters, summed. The caller holds the lock."""
        return _Totals(*(sum(getattr(sh.counters, f) for sh in self.shards.values())
                         for f in _Totals._fields))

    def shard_sizes(self, fresh_s: float = SHARD_FRESH_S) -> dict[int, int]:
        """The size of each shard heard from in the last ``fresh_s`` seconds: those that
        answer, for the learner to draw from."""
        now = time.monotonic()
        with self._lock:
            return {i: sh.stats.size for i, sh in self.shards.items()
                    if sh.stats is not None and now - sh.heard <= fresh_s}

    def attach(self, session: zenoh.Session, keys: Keys) -> None:
        session.declare_subscriber(keys.all_actor_status,
                                   defended(ActorStatus, self._on_status, self.rejections))
        session.declare_subscriber(keys.all_episodes,
                                   defended(Episode, self._on_episode, self.rejections))
        session.declare_subscriber(keys.of_shard(None).replay_stats,
                                   defended(ReplayStats, self._on_replay, self.rejections))
        session.liveliness().declare_subscriber(keys.all_alive("actor"), self._on_token,
                                                history=True)

    def _on_status(self, msg: ActorStatus, _where: str) -> None:
        with self._lock:
            self.counts.setdefault(msg.actor, _ActorCount()).report(msg.incarnation, msg.env_steps,
                                                                    msg.unsent)
            self.statuses[msg.actor] = msg

    def _on_episode(self, msg: Episode, _where: str) -> None:
        with self._lock:
            self.episodes += 1
            self.recent_scores.append(msg.score)
            self.score_max = max(self.score_max, msg.score)
            self.new_episodes.append({
                "time": round(time.time(), 3), "env_steps": self._env_steps(),
                **dataclasses.asdict(msg)})

    def _on_replay(self, msg: ReplayStats, where: str) -> None:
        shard = where.rsplit("/", 2)[-2]  # dino/<run>/replay/<shard>/stats
        if not shard.isdigit():
            self.rejections.add("bad_field_value", f"{where}: no shard index")
            return
        with self._lock:
            sh = self.shards.setdefault(int(shard), _Shard(_ReplayCounters()))
            lost_before = sh.counters.lost
            restarted = sh.counters.update(msg)
            if restarted is None:
                return
            if restarted:
                log.warning("replay shard %s restarted with %d transitions: %d accepted since "
                            "its last snapshot are lost (%d in this run)", shard, msg.size,
                            sh.counters.lost - lost_before, self.replay_counters.lost)
            sh.stats, sh.heard = msg, time.monotonic()

    def _on_token(self, sample: zenoh.Sample) -> None:
        actor = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(actor)
            else:
                self.alive.discard(actor)

    def newest_policy_version(self, wait_s: float) -> int:
        """The newest weights version any actor is known to act with, after waiting up to
        ``wait_s`` for the replay's stats and for a status of each live actor: a restarted
        learner goes on from there, so that versions never go backwards or repeat within a
        run. The replay's stats alone lag: they name the version of each actor's last chunk."""
        deadline = time.monotonic() + wait_s
        while not self._heard_versions() and time.monotonic() < deadline:
            time.sleep(0.05)
        with self._lock:
            versions = [m.policy_version for m in self.statuses.values()]
            if self.replay is not None:
                versions += [a.get("policy_version", 0) for a in self.replay.actors.values()]
            return max(versions, default=0)

    def _heard_versions(self) -> bool:
        with self._lock:
            if self.replay is None:
                return False
            if not self.replay.actors:  # a new run: no actor has acted yet
                return True
            return bool(self.statuses) and self.alive <= self.statuses.keys()

    def alive_actors(self) -> set[str]:
        with self._lock:
            return set(self.alive)

    def env_steps(self) -> int:
        """Environment steps of the run: every actor, stopped and restarted ones included."""
        with self._lock:
            return self._env_steps()

    def _env_steps(self) -> int:
        """The sum over actor ids; the caller holds the lock."""
        return sum(c.total for c in self.counts.values())

    def take_new_episodes(self) -> list[dict]:
        with self._lock:
            episodes, self.new_episodes = self.new_episodes, []
            return episodes

    def carried(self) -> dict:
        """What a checkpoint keeps so that a resumed learner counts on."""
        with self._lock:
            return {"actors": {a: c.carried() for a, c in self.counts.items()},
                    "episodes": self.episodes, "score_max": self.score_max,
                    "recent_scores": list(self.recent_scores),
                    "replays": {str(i): sh.counters.carried() for i, sh in self.shards.items()}}

    def snapshot(self, weights_version: int) -> dict:
        now = time.monotonic()
        with self._lock:
            replay = self.replay
            scores = list(self.recent_scores)
            acting = replay.actors if replay else {}
            streams = replay.streams if replay else {}
            # Policy lag of the actors playing now: alive, and heard from by the replay.
            lags = [weights_version - a["policy_version"] for actor, a in acting.items()
                    if actor in self.alive and a.get("policy_version", 0) > 0]
            return {
                "env_steps": self._env_steps(),
                "replay_heard": replay is not None,
                "transitions": self.replay_counters.inserted,
                "replay_size": replay.size if replay else 0,
                "replay_shards": {str(i): {"size": sh.stats.size if sh.stats else 0,
                                           "inserted": sh.counters.inserted,
                                           "sampled": sh.counters.sampled,
                                           "answering": sh.stats is not None and
                                           now - sh.heard <= SHARD_FRESH_S}
                                  for i, sh in sorted(self.shards.items())},
                "replay_sampled": self.replay_counters.sampled,
                "replay_lost_transitions": self.replay_counters.lost,
                "replay_restarts": self.replay_counters.restarts,
                "replay_lost_chunks": streams.get("lost", 0),
                "replay_duplicated_chunks": streams.get("duplicated", 0),
                "replay_resent_chunks": streams.get("resent", 0),
                "replay_recovered_chunks": streams.get("recovered", 0),
                "replay_log_torn": replay.log.get("torn", 0) if replay else 0,
                "actor_unsent_lost_steps": sum(c.unsent_lost for c in self.counts.values()),
                "replay_late_chunks": streams.get("out_of_order", 0),
                "actor_restarts": streams.get("restarts", 0),
                "replay_rejected": dict(replay.rejected) if replay else {},
                "replay_rate_limited": dict(replay.rate_limited) if replay else {},
                "replay_priorities_updated": replay.priorities_updated if replay else 0,
                "episodes": self.episodes,
                "score_mean10": sum(scores) / len(scores) if scores else None,
                "score_max": self.score_max,
                "actors_alive": len(self.alive),
                "actor_policy_versions": {a: m.policy_version for a, m in self.statuses.items()},
                "actors_rejected": dict(sum((Counter(m.rejected) for m in self.statuses.values()),
                                            Counter())),
                "actors_waited_s": round(sum(m.waited_s for m in self.statuses.values()), 2),
                "policy_lag": max(lags) if lags else None,
            }
