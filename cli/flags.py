"""Command-line flags and environment variables from a settings dataclass.

Each field becomes ``--field-name`` with the field's docstring as help; the environment
variable ``DINO_FIELD_NAME`` (or another prefix a command names) overrides the default (for
containers), and a flag overrides both. A field typed ``Literal[...]`` accepts only those values.
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import os
import textwrap
import typing

from proto.bounds import Range
from proto.runs import ResumeMode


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


@dataclasses.dataclass(frozen=True)
class Option:
    """One settings field as a command-line flag."""

    name: str  # the field's name
    flag: str  # --name-with-dashes, maybe prefixed
    kind: type  # bool, int, float or str
    choices: tuple | None
    default: typing.Any
    doc: str
    bounds: Range | None = None
    env_prefix: str = "DINO_"

    @property
    def dest(self) -> str:
        return self.flag[2:].replace("-", "_")

    @property
    def env(self) -> str:
        return self.env_prefix + self.dest.upper()

    def convert(self, text: str):
        if self.kind is bool:
            return _parse_bool(text)
        value = self.kind(text)
        if self.bounds is not None and value not in self.bounds:
            raise argparse.ArgumentTypeError(f"expected {self.bounds}, got {text}")
        return value


def options(cls, defaults: dict | None = None, env_prefix: str = "DINO_") -> list[Option]:
    """The flags of dataclass ``cls``; ``defaults`` replace some fields' own defaults (None:
    no default, the field's doc says what then), and ``env_prefix`` starts the names of their
    environment variables."""
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls, include_extras=True)
    out = []
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        bounds = next((m for m in getattr(hint, "__metadata__", ()) if isinstance(m, Range)), None)
        hint = typing.get_args(hint)[0] if typing.get_origin(hint) is typing.Annotated else hint
        choices = typing.get_args(hint) if typing.get_origin(hint) is typing.Literal else None
        kind = type(choices[0]) if choices else hint
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        default = (defaults or {}).get(f.name, default)
        out.append(Option(f.name, "--" + f.name.replace("_", "-"), kind, choices,
                          default, docs.get(f.name, ""), bounds, env_prefix))
    return out


def add_options(parser: argparse.ArgumentParser, opts: list[Option]) -> None:
    """One flag per option; its environment variable, where set, replaces the default."""
    for o in opts:
        default = o.default
        if o.env in os.environ:
            text = os.environ[o.env]
            try:
                default = o.convert(text)
            except argparse.ArgumentTypeError as exc:
                parser.error(f"environment variable {o.env}={text!r}: {exc}")
            except ValueError:
                parser.error(f"environment variable {o.env}={text!r} is not a valid {o.kind.__name__}")
            if o.choices and default not in o.choices:
                parser.error(f"environment variable {o.env}={text!r} is not one of "
                             f"{', '.join(map(str, o.choices))}")
        told = [*([] if default is None else [f"default: {default}"]),
                *([] if o.bounds is None else [str(o.bounds)]), f"env {o.env}"]
        common = {"default": default, "dest": o.dest, "help": f"{o.doc} ({'; '.join(told)})"}
        if o.kind is bool:
            parser.add_argument(o.flag, type=_parse_bool, nargs="?", const=True, metavar="BOOL",
                                **common)
        elif o.choices == typing.get_args(ResumeMode):  # the flag alone means yes
            parser.add_argument(o.flag, nargs="?", const="yes", choices=o.choices, **common)
        else:
            parser.add_argument(o.flag, type=_converter(o), choices=o.choices, **common)


def _converter(o: Option):
    """What argparse converts the flag's text with: the type, checked against its range."""
    if o.bounds is None:
        return o.kind

    def convert(text: str):
        return o.convert(text)
    convert.__name__ = o.kind.__name__  # argparse's message for a non-number: "invalid int value"
    return convert


def add_settings(parser: argparse.ArgumentParser, cls, defaults: dict | None = None) -> None:
    """Add one flag per field of dataclass ``cls``."""
    add_options(parser, options(cls, defaults))


def settings_from(args: argparse.Namespace, cls):
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})


def to_flags(settings) -> list[str]:
    """The flags that give a service exactly these settings."""
    flags = []
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        flags += ["--" + f.name.replace("_", "-"), str(value).lower() if isinstance(value, bool) else str(value)]
    return flags


def flag_value(argv: list[str], flag: str) -> str | None:
    """The value ``argv`` gives ``flag`` (``--flag VALUE`` or ``--flag=VALUE``; the first where
    it is given twice), else None: for reading a flag before, or without, a parser."""
    for i, arg in enumerate(argv):
        if arg == flag and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(flag + "="):
            return arg.split("=", 1)[1]
    return None
