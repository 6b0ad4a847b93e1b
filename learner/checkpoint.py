"""Checkpoints of a run: written atomically, read back by --resume.

``runs/<run>/checkpoints/learner.pt`` holds everything the learner needs to go on
(networks, optimizer, counters, weights version, what it knew of the fleet);
``weights.msgpack`` beside it is the online network as a Weights message, the form
any policy consumer (an actor, ``dino eval``) reads; ``weights_version`` the newest version
published, recorded at each broadcast.
"""
from __future__ import annotations

import io
import json
import os
from pathlib import Path

import torch

from proto.messages import encode
from proto.network import to_weights
from proto.runs import WEIGHTS_FILE

from .trainer import Trainer

STATE_FILE = "learner.pt"
VERSION_FILE = "weights_version"
BEST_DIR = "best"
"""Beside checkpoints/: the weights of the best evaluation round, and that round's figures."""
BEST_FIGURES = "evaluation.json"


class CheckpointError(RuntimeError):
    pass


def checkpoint_dir(runs_dir: str, run: str) -> Path:
    return Path(runs_dir) / run / "checkpoints"


def _write_atomic(path: Path, data: bytes, durable: bool = True) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        if durable:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)  # readers see the old file or the new one, never half of one


def record_version(directory: Path, version: int) -> None:
    """Written before each broadcast: a learner killed between two checkpoints goes on above
    every version it published, even one no actor took. A killed process loses nothing
    the kernel holds, so this needs no fsync (only a crash of the machine could lose it)."""
    directory.mkdir(parents=True, exist_ok=True)
    _write_atomic(directory / VERSION_FILE, str(version).encode(), durable=False)


def recorded_version(directory: Path) -> int:
    try:
        return int((directory / VERSION_FILE).read_text())
    except (OSError, ValueError):
        return 0


def save_best(directory: Path, weights: bytes, figures: dict) -> None:
    """The best round's encoded weights (what ``dino eval --policy`` reads) and figures."""
    directory.mkdir(parents=True, exist_ok=True)
    _write_atomic(directory / WEIGHTS_FILE, weights)
    _write_atomic(directory / BEST_FIGURES, json.dumps(figures, indent=1).encode())


def read_best(directory: Path) -> dict | None:
    try:
        return json.loads((directory / BEST_FIGURES).read_text())
    except (OSError, ValueError):
        return None


def save(directory: Path, trainer: Trainer, weights_version: int, fleet: dict,
         evaluations: dict | None = None) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save({"trainer": trainer.state_dict(), "arch": trainer.online.arch,
                "weights_version": weights_version, "fleet": fleet,
                "evaluations": evaluations}, buf)
    _write_atomic(directory / STATE_FILE, buf.getvalue())
    _write_atomic(directory / WEIGHTS_FILE, encode(to_weights(trainer.online, weights_version)))


def exists(directory: Path) -> bool:
    return (directory / STATE_FILE).is_file()


def load(directory: Path, trainer: Trainer) -> dict:
    """Restore ``trainer`` from ``directory``; returns the rest of the checkpoint."""
    path = directory / STATE_FILE
    if not exists(directory):
        raise CheckpointError(f"no checkpoint at {path}; start without --resume, or pass the "
                              f"--run and --runs-dir of the run to continue")
    try:
        state = torch.load(path, map_location=trainer.device, weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"checkpoint {path} is unreadable ({type(exc).__name__}); "
                              f"restore it from a copy or start a new run") from None
    if state["arch"] != trainer.online.arch:
        raise CheckpointError(f"checkpoint {path} is for network {state['arch']}, not "
                              f"{trainer.online.arch}; pass the same --n-actions and --dueling")
    trainer.load_state_dict(state["trainer"])
    return state
