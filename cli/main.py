"""``dino``: run the services, one per sub-command, or all of them with ``dino up``."""
from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time

from proto.transport import DEFAULT_ROUTER, RouterUnreachable

from .settings import add_settings, settings_from

BENCHES = ("learner",)


class OneLineParser(argparse.ArgumentParser):
    """Bad input gets one line that names the fix, and exit status 2."""

    def error(self, message: str) -> None:
        sys.stderr.write(f"{self.prog}: error: {message} (see '{self.prog} --help')\n")
        sys.exit(2)


def _setup_logging(service: str) -> None:
    logging.basicConfig(level=os.environ.get("DINO_LOG_LEVEL", "INFO"),
                        format=f"%(asctime)s {service:<7} %(levelname)-7s %(message)s",
                        datefmt="%H:%M:%S", stream=sys.stdout, force=True)


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _parser() -> argparse.ArgumentParser:
    from actor.service import ActorSettings
    from learner.settings import ALGOS, DEVICES, LOSSES, LearnerSettings
    from replay.service import ReplaySettings

    from .up import UpSettings

    parser = OneLineParser(prog="dino", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    up = sub.add_parser("up", help="run router, replay, learner and N actors on this machine")
    add_settings(up, UpSettings, choices={"algo": ALGOS})
    router = sub.add_parser("router", help="run a Zenoh router")
    router.add_argument("--listen", default=os.environ.get("DINO_LISTEN", DEFAULT_ROUTER),
                        help="endpoint to listen on (env DINO_LISTEN)")
    add_settings(sub.add_parser("replay", help="run the replay service"), ReplaySettings)
    add_settings(sub.add_parser("learner", help="run the learner"), LearnerSettings,
                 choices={"algo": ALGOS, "loss": LOSSES, "device": DEVICES, "n_actions": (2, 3)})
    add_settings(sub.add_parser("actor", help="run one actor (a headless Chromium)"), ActorSettings,
                 choices={"transport": ("websocket", "selenium"), "n_actions": (2, 3)})
    bench = sub.add_parser("bench", help="run a benchmark; it prints a final JSON line")
    bench.add_argument("name", choices=BENCHES, help="what to measure")
    bench.add_argument("args", nargs=argparse.REMAINDER, help="the benchmark's own flags")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "up" and args.actors < 1:
        parser.error(f"argument --actors: expected 1 or more, got {args.actors}")
    if args.command == "up" and args.resume and not args.run:
        parser.error("--resume needs --run RUN_ID, the run to continue")
    if args.command == "bench":
        import importlib
        return importlib.import_module(f"bench.{args.name}").main(args.args)
    _setup_logging(args.command)
    stop = _stop_on_signals()
    try:
        if args.command == "up":
            from .up import UpSettings, run_up
            return run_up(settings_from(args, UpSettings), stop)
        if args.command == "router":
            from proto.transport import run_router
            run_router(args.listen, stop)
        elif args.command == "replay":
            from replay.service import ReplaySettings, SnapshotError, run
            try:
                run(settings_from(args, ReplaySettings), stop)
            except SnapshotError as exc:
                print(f"dino replay: error: {exc}", file=sys.stderr)
                return 1
        elif args.command == "learner":
            from learner.checkpoint import CheckpointError
            from learner.service import run
            from learner.settings import LearnerSettings
            try:
                run(settings_from(args, LearnerSettings), stop)
            except CheckpointError as exc:
                print(f"dino learner: error: {exc}", file=sys.stderr)
                return 1
        elif args.command == "actor":
            from actor.browser import BrowserMissing
            from actor.service import ActorSettings, run
            try:
                run(settings_from(args, ActorSettings), stop)
            except BrowserMissing as exc:
                print(f"dino actor: error: {exc}", file=sys.stderr)
                return 1
    except RouterUnreachable as exc:
        print(f"dino {args.command}: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
