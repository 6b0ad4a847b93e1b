"""``dino``: run the services, one per sub-command, or all of them with ``dino up``."""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import threading

from .presets import PRESETS, preset_name
from .services import SERVICES
from .flags import add_settings, settings_from

BENCHES = ("codec", "delivery", "env", "fleet", "learner", "optimizer", "pipeline", "replay",
           "soak")

COMMANDS = {
    "up": "run router, replay, learner and N actors on this machine",
    **{name: service.help for name, service in SERVICES.items()},
    "eval": "play seeded episodes with a policy (scripted, random, always-jump or a checkpoint)",
    "report": "regenerate docs/results.md and its figures from run folders",
    "secrets": "make a run's credentials (dino up does it itself; compose needs them first)",
    "bench": "run a benchmark; it prints a final JSON line",
}
# The commands that run no service: each a module of cli/ with add_flags(parser) and
# run(args, parser), which returns the exit status.
TOOLS = {"eval": "cli.evaluate", "report": "cli.report", "secrets": "cli.secrets"}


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


def _add_options(command: str, parser: argparse.ArgumentParser, argv: list[str]) -> None:
    """The flags of one command; imported only when that command runs (services stay lean)."""
    if command in TOOLS:
        importlib.import_module(TOOLS[command]).add_flags(parser)
        return
    if command == "bench":  # the benchmark reads the flags after its name itself
        parser.add_argument("name", choices=BENCHES, help="what to measure")
        flags = parser.add_argument("flags", nargs=argparse.REMAINDER,
                                    help="the benchmark's own flags (dino bench NAME --help)")
        flags.required = False  # else a missing name is told as "name, flags" missing
        return
    preset = preset_name(argv)
    if preset not in PRESETS:
        parser.error(f"unknown preset {preset!r} (--preset or DINO_PRESET): choose one of "
                     f"{', '.join(PRESETS)}")
    parser.add_argument("--preset", choices=PRESETS, default=preset,
                        help="named settings that replace some defaults: best (the defaults) "
                             "or paper (the paper's hyperparameters); env DINO_PRESET")
    if command == "up":
        from .up import add_up_options
        add_up_options(parser, PRESETS[preset])
    else:
        add_settings(parser, SERVICES[command].settings, PRESETS[preset])


def _parser(argv: list[str]) -> tuple[argparse.ArgumentParser, argparse.ArgumentParser | None]:
    """The ``dino`` parser, and the parser of the command ``argv`` names (None: none), the
    only one given its flags."""
    parser = OneLineParser(prog="dino", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    command_parser = None
    for command, help_text in COMMANDS.items():
        p = sub.add_parser(command, help=help_text)
        if command == chosen:
            _add_options(command, p, argv)
            command_parser = p
    return parser, command_parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser, command = _parser(argv)
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # told by the command's parser, whose --help lists its flags
        (command or parser).error(f"unrecognized arguments: {' '.join(unknown)}")
    if args.command in TOOLS:
        return importlib.import_module(TOOLS[args.command]).run(args, command)
    if args.command == "bench":
        return importlib.import_module(f"bench.{args.name.replace('-', '_')}").main(args.flags)
    if args.command == "up":
        from .up import run_up, up_settings
        up, services = up_settings(args, command)
        _setup_logging("up")
        return run_up(up, services, _stop_on_signals(), argv, args.preset)
    service = SERVICES[args.command]
    settings = settings_from(args, service.settings)
    _setup_logging(args.command)
    try:
        service.run(settings, _stop_on_signals())
    except service.fatal as exc:
        print(f"dino {args.command}: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
