"""Command-line flags and environment variables from a settings dataclass.

Each field becomes ``--field-name`` with the field's docstring as help; the
environment variable ``DINO_FIELD_NAME`` overrides the default (for containers).
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import os
import textwrap
import typing


def field_docs(cls) -> dict[str, str]:
    """The docstrings written under each field of a dataclass."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _parse_bool(text: str) -> bool:
    value = text.strip().lower()
    if value in ("1", "true", "yes", "on"):
        return True
    if value in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


RESUME_MODES = ("no", "yes", "auto")
"""--resume: start the run afresh, continue it (what it needs must be there), or continue it
where its files are there and start it afresh where not (for services a supervisor restarts)."""


def add_settings(parser: argparse.ArgumentParser, cls, choices: dict | None = None) -> None:
    """Add one flag per field of dataclass ``cls``; ``choices`` restricts some fields."""
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        kind = hints[f.name]
        env = "DINO_" + f.name.upper()
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        convert = _parse_bool if kind is bool else kind
        if env in os.environ:
            try:
                default = convert(os.environ[env])
            except (ValueError, argparse.ArgumentTypeError):
                parser.error(f"environment variable {env}={os.environ[env]!r} is not a valid {kind.__name__}")
        options = {"choices": (choices or {}).get(f.name)}
        if env in os.environ and options["choices"] and default not in options["choices"]:
            parser.error(f"environment variable {env}={os.environ[env]!r} is not one of "
                         f"{', '.join(map(str, options['choices']))}")
        help_text = f"{docs.get(f.name, '')} (default: {default}; env {env})"
        if kind is bool:
            parser.add_argument(flag, type=_parse_bool, nargs="?", const=True, default=default,
                                metavar="BOOL", help=help_text)
        elif options["choices"] == RESUME_MODES:  # the flag alone means yes
            parser.add_argument(flag, nargs="?", const="yes", default=default, help=help_text,
                                **options)
        else:
            parser.add_argument(flag, type=kind, default=default, help=help_text, **options)


def settings_from(args: argparse.Namespace, cls):
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})
