"""``dino eval``: play N seeded episodes with a policy and report the game's scores.

    dino eval --policy scripted|random|always-jump|best|CHECKPOINT --episodes N --seed S
              [--max-steps 10000] [--n-actions 2|3] [--workers W] [--record run.gif|run.mp4]
              [--out eval.json]

Its flags are evaluation's own (EvalSettings) and the game's, named as the actor's
(ActorSettings' GAME_FIELDS); actor/evaluation.py plays the episodes.
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys

from actor.browser import BrowserDied, BrowserMissing
from actor.evaluation import (BASELINE_ACTIONS, GAME_DEFAULTS, GAME_FIELDS, EvalSettings,
                              Recorder, evaluate, load_policy)
from actor.settings import ActorSettings

from .flags import Option, add_options, options, settings_from

ENV_PREFIX = "DINO_EVAL_"  # not the services' DINO_*, which an actor's container sets
N_ACTIONS = (f"2 (noop, jump) or 3 (noop, jump, duck); default: the checkpoint's, else "
             f"{BASELINE_ACTIONS}")


def _options() -> list[Option]:
    game = [o for o in options(ActorSettings, GAME_DEFAULTS, ENV_PREFIX) if o.name in GAME_FIELDS]
    return [*options(EvalSettings, env_prefix=ENV_PREFIX),
            *(dataclasses.replace(o, doc=N_ACTIONS) if o.name == "n_actions" else o for o in game)]


def add_flags(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    add_options(parser, _options())


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    settings = settings_from(args, EvalSettings)
    game = {name: getattr(args, name) for name in GAME_FIELDS}
    if settings.record and settings.record_episode >= settings.episodes:
        parser.error("--record-episode must name one of the episodes played")
    if settings.record and settings.workers > 1:
        parser.error("--workers must be 1 with --record")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        policy, game["n_actions"] = load_policy(settings.policy, game["n_actions"], settings.seed)
        recorder = Recorder(settings.record, game["frame_skip"]) if settings.record else None
    except (FileNotFoundError, ValueError) as exc:
        print(f"dino eval: error: {exc}", file=sys.stderr)
        return 2
    try:
        evaluate(settings, game, policy, recorder)
    except BrowserMissing as exc:
        print(f"dino eval: error: {exc}", file=sys.stderr)
        return 1
    except BrowserDied as exc:
        print(f"dino eval: error: the browser failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\ndino eval: interrupted", file=sys.stderr)
        return 130
    return 0
