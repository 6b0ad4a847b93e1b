"""What every service agrees on about a run besides its messages: its files, how it resumes."""
from __future__ import annotations

from pathlib import Path
from typing import Literal, get_args

WEIGHTS_FILE = "weights.msgpack"
"""A checkpoint folder's online network, as an encoded Weights message: what any policy
consumer (an actor, dino eval) reads."""
BEST_AGENT = Path(__file__).resolve().parent.parent / "results" / "best"
"""The shipped agent's checkpoint folder (dino eval --policy best)."""

ResumeMode = Literal["no", "yes", "auto"]
"""--resume: start the run afresh, continue it (what it needs must be there), or continue it
where its files are there and start afresh where not (for services a supervisor restarts)."""
RESUME_MODES = get_args(ResumeMode)


def resumes(mode: ResumeMode, files_there: bool) -> bool:
    """Whether a service started with ``--resume mode`` continues from its files."""
    return mode == "yes" or (mode == "auto" and files_there)
