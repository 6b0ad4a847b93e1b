"""What the learner hears from the actors and the replay, kept for its log."""
from __future__ import annotations

import dataclasses
import threading
import time
from collections import deque

import zenoh

from proto.keys import Keys
from proto.messages import ActorStatus, Episode, ReplayStats
from proto.transport import Rejections, defended


class _ActorCount:
    """An actor id's env steps across its incarnations (its process restarts)."""

    def __init__(self, incarnation: int = -1, earlier: int = 0, last: int = 0) -> None:
        self.incarnation = incarnation
        self.earlier = earlier  # steps of the id's earlier incarnations
        self.last = last  # steps reported by its current incarnation

    def report(self, incarnation: int, env_steps: int) -> None:
        if incarnation < self.incarnation:
            return  # a departed process's last status, arriving late
        if incarnation > self.incarnation:
            self.earlier, self.incarnation = self.earlier + self.last, incarnation
        self.last = env_steps

    @property
    def total(self) -> int:
        return self.earlier + self.last

    def carried(self) -> list[int]:
        return [self.incarnation, self.earlier, self.last]


class Monitor:
    """Counters of the fleet: actor statuses, episodes, replay stats, liveness."""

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
        self.replay: ReplayStats | None = None
        self._lock = threading.Lock()

    def attach(self, session: zenoh.Session, keys: Keys) -> None:
        session.declare_subscriber(keys.all_actor_status,
                                   defended(ActorStatus, self._on_status, self.rejections))
        session.declare_subscriber(keys.all_episodes,
                                   defended(Episode, self._on_episode, self.rejections))
        session.declare_subscriber(keys.replay_stats,
                                   defended(ReplayStats, self._on_replay, self.rejections))
        session.liveliness().declare_subscriber(keys.all_alive("actor"), self._on_token,
                                                history=True)

    def _on_status(self, msg: ActorStatus, _where: str) -> None:
        with self._lock:
            self.counts.setdefault(msg.actor, _ActorCount()).report(msg.incarnation, msg.env_steps)
            self.statuses[msg.actor] = msg

    def _on_episode(self, msg: Episode, _where: str) -> None:
        with self._lock:
            self.episodes += 1
            self.recent_scores.append(msg.score)
            self.score_max = max(self.score_max, msg.score)
            self.new_episodes.append({
                "time": round(time.time(), 3), "env_steps": sum(c.total for c in self.counts.values()),
                **dataclasses.asdict(msg)})

    def _on_replay(self, msg: ReplayStats, _where: str) -> None:
        with self._lock:
            self.replay = msg

    def _on_token(self, sample: zenoh.Sample) -> None:
        actor = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(actor)
            else:
                self.alive.discard(actor)

    def env_steps(self) -> int:
        """Environment steps of the run: every actor, stopped and restarted ones included."""
        with self._lock:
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
                    "recent_scores": list(self.recent_scores)}

    def snapshot(self, weights_version: int) -> dict:
        with self._lock:
            replay = self.replay
            scores = list(self.recent_scores)
            acting = replay.actors if replay else {}
            streams = replay.streams if replay else {}
            # Policy lag of the actors playing now: alive, and heard from by the replay.
            lags = [weights_version - a["policy_version"] for actor, a in acting.items()
                    if actor in self.alive and a.get("policy_version", 0) > 0]
            return {
                "env_steps": sum(c.total for c in self.counts.values()),
                "transitions": replay.inserted if replay else 0,
                "replay_size": replay.size if replay else 0,
                "replay_sampled": replay.sampled if replay else 0,
                "replay_lost_chunks": streams.get("lost", 0),
                "replay_duplicated_chunks": streams.get("duplicated", 0),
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
                "actors_rejected": sum(m.rejected for m in self.statuses.values()),
                "actors_waited_s": round(sum(m.waited_s for m in self.statuses.values()), 2),
                "policy_lag": max(lags) if lags else None,
            }
