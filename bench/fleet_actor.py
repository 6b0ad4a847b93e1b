"""The actors of one fleet host: each the actor service's own code (``actor.service.play``:
chunks, credit, acknowledgements, the weights subscription and decoding, status, liveliness)
on a session of its own, playing the recorded game at a browser's pace and acting at random,
so that many of them fit on few cores. One thread per actor, in one process per host.

    python -m bench.fleet_actor --router R --run RUN --ids a-0,a-1 [--credentials-dir D]
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import threading
from pathlib import Path

import numpy as np

from actor.service import EpsilonGreedy, play
from actor.settings import ActorSettings
from proto.access import actor_user

from . import game_frames
from .recorded_game import BROWSER_RATE, RecordedGame


class RandomPlay(EpsilonGreedy):
    """Takes and decodes every weights version as an actor does, and acts at random: a
    forward pass per step for every actor of a large fleet would take more cores than the
    bench has."""

    def on_progress(self, msg, _where: str = "") -> None:
        pass

    def act(self, obs: np.ndarray) -> int:
        return int(self.rng.integers(self.n_actions))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--router", required=True)
    parser.add_argument("--run", required=True)
    parser.add_argument("--ids", required=True, help="actor ids, comma-separated")
    parser.add_argument("--credentials-dir", default="",
                        help="the run's secrets: each actor connects as actor.<id>")
    parser.add_argument("--rate", type=float, default=BROWSER_RATE, help="steps/s of each actor")
    parser.add_argument("--replay-shards", type=int, default=1)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(message)s")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    arrays = game_frames.load()
    threads = []
    for i, actor in enumerate(args.ids.split(",")):
        credentials = str(Path(args.credentials_dir) / actor_user(actor)) if args.credentials_dir else ""
        settings = dataclasses.replace(ActorSettings(), router=args.router, run=args.run, id=actor,
                                       credentials=credentials, seed=i,
                                       replay_shards=args.replay_shards, shm_mb=0)
        env = RecordedGame(args.rate, settings.n_actions, arrays=arrays)
        thread = threading.Thread(target=play, args=(settings, env, stop, RandomPlay),
                                  name=actor, daemon=True)
        thread.start()
        threads.append(thread)
    while not stop.wait(0.5):
        if not all(t.is_alive() for t in threads):
            stop.set()  # an actor failed (its traceback is in the log): stop them all
    for thread in threads:
        thread.join(timeout=15)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
