"""The field tables of ``proto/README.md``, generated from the message declarations.

``python -m proto.doc`` rewrites every block between ``<!-- fields:<type> -->`` and
``<!-- /fields -->`` in the README; a test checks that the README says what the code does.
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

from .messages import MESSAGE_TYPES

README = Path(__file__).with_name("README.md")
BLOCK = re.compile(r"(<!-- fields:(\w+) -->\n).*?(<!-- /fields -->)", re.S)


def _older(kind) -> str:
    """What a receiver makes of the earlier versions it still accepts."""
    return "".join(f" (version {v} is still accepted, read as " +
                   ", ".join(f"`{k}` `{x if isinstance(x, str) else json.dumps(x)}`"
                             for k, x in values.items()) + ")"
                   for v, values in sorted(kind.OLDER.items()))


def table(kind) -> str:
    rows = [f"Version {kind.VERSION}{_older(kind)}; a payload of at most {kind.MAX_BYTES:,} bytes.", "",
            "| field | type | values | meaning |", "|---|---|---|---|"]
    for f in kind.FIELDS:
        wire, values = f.kind.doc()
        rows.append(f"| `{f.name}` | {wire} | {values} | {f.doc} |")
    return "\n".join(rows) + "\n"


def update(text: str) -> str:
    return BLOCK.sub(lambda m: m.group(1) + table(MESSAGE_TYPES[m.group(2)]) + m.group(3), text)


def main() -> int:
    text = README.read_text()
    README.write_text(update(text))
    missing = set(MESSAGE_TYPES) - set(block_names(text))
    if missing:
        print(f"proto/README.md has no field table for: {', '.join(sorted(missing))}", file=sys.stderr)
        return 1
    return 0


def block_names(text: str) -> list[str]:
    return [m.group(2) for m in BLOCK.finditer(text)]


if __name__ == "__main__":
    sys.exit(main())
