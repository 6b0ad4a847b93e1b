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

from .settings import RESUME_MODES, add_settings, settings_from

BENCHES = ("env", "learner", "pipeline", "replay")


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


COMMANDS = {
    "up": "run router, replay, learner and N actors on this machine",
    "router": "run a Zenoh router",
    "replay": "run the replay service",
    "learner": "run the learner",
    "actor": "run one actor (a headless Chromium)",
    "eval": "play seeded episodes with a policy (scripted, random, always-jump or a checkpoint)",
    "bench": "run a benchmark; it prints a final JSON line",
}


def _add_options(command: str, parser: argparse.ArgumentParser) -> None:
    """The flags of one command; imported only when that command runs (services stay lean)."""
    if command == "up":
        from learner.settings import ALGOS

        from .up import UpSettings
        add_settings(parser, UpSettings, choices={"algo": ALGOS, "resume": RESUME_MODES})
    elif command == "router":
        parser.add_argument("--listen", default=os.environ.get("DINO_LISTEN", DEFAULT_ROUTER),
                            help="endpoint to listen on (env DINO_LISTEN)")
    elif command == "replay":
        from replay.settings import ReplaySettings
        add_settings(parser, ReplaySettings, choices={"resume": RESUME_MODES})
    elif command == "learner":
        from learner.settings import ALGOS, DEVICES, LOSSES, LearnerSettings
        add_settings(parser, LearnerSettings,
                     choices={"algo": ALGOS, "loss": LOSSES, "device": DEVICES, "n_actions": (2, 3),
                              "resume": RESUME_MODES})
    elif command == "actor":
        from actor.settings import TRANSPORTS, ActorSettings
        add_settings(parser, ActorSettings, choices={"transport": TRANSPORTS, "n_actions": (2, 3)})
    elif command == "bench":
        parser.add_argument("name", choices=BENCHES, help="what to measure (then its own flags)")


def _parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = OneLineParser(prog="dino", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for command, help_text in COMMANDS.items():
        p = sub.add_parser(command, help=help_text)
        if command == chosen:
            _add_options(command, p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # These two parse their own flags (and their own --help).
    if argv[:1] == ["eval"]:
        from actor.evaluate import main as evaluate
        return evaluate(argv[1:])
    if argv[:1] == ["bench"] and argv[1:2] and argv[1] in BENCHES:
        import importlib
        return importlib.import_module(f"bench.{argv[1]}").main(argv[2:])
    parser = _parser(argv)
    args = parser.parse_args(argv)
    if args.command == "up" and args.actors < 1:
        parser.error(f"argument --actors: expected 1 or more, got {args.actors}")
    if args.command == "up" and args.resume == "yes" and not args.run:
        parser.error("--resume needs --run RUN_ID, the run to continue")
    _setup_logging(args.command)
    stop = _stop_on_signals()
    if args.command == "up":
        from .up import UpSettings, run_up
        return run_up(settings_from(args, UpSettings), stop)
    # Each service's own start-up errors (say what to fix) next to the router's.
    fatal: tuple[type[Exception], ...] = (RouterUnreachable,)
    if args.command == "router":
        from proto.transport import run_router

        def start() -> None:
            run_router(args.listen, stop)
    elif args.command == "replay":
        from replay.service import SnapshotError, run
        from replay.settings import ReplaySettings
        fatal += (SnapshotError,)

        def start() -> None:
            run(settings_from(args, ReplaySettings), stop)
    elif args.command == "learner":
        from learner.checkpoint import CheckpointError
        from learner.service import run
        from learner.settings import LearnerSettings
        fatal += (CheckpointError,)

        def start() -> None:
            run(settings_from(args, LearnerSettings), stop)
    else:
        from actor.browser import BrowserMissing
        from actor.service import run
        from actor.settings import ActorSettings
        fatal += (BrowserMissing,)

        def start() -> None:
            run(settings_from(args, ActorSettings), stop)
    try:
        start()
    except fatal as exc:
        print(f"dino {args.command}: error: {exc}", file=sys.stderr)
        return 1
    return 0

if __name__ == "__main__":
    sys.exit(main())
