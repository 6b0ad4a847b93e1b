"""What every service agrees on about a run besides its messages: how it resumes."""
from __future__ import annotations

from typing import Literal, get_args

ResumeMode = Literal["no", "yes", "auto"]
"""--resume: start the run afresh, continue it (what it needs must be there), or continue it
where its files are there and start afresh where not (for services a supervisor restarts)."""
RESUME_MODES = get_args(ResumeMode)


def resumes(mode: ResumeMode, files_there: bool) -> bool:
    """Whether a service started with ``--resume mode`` continues from its files."""
    return mode == "yes" or (mode == "auto" and files_there)
