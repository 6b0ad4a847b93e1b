"""A finished (or running) run, read back from its folder: what ``dino report`` is made of.

A run folder holds ``metrics.jsonl`` (one row per learner log window), ``episodes.jsonl``
(one row per finished episode), ``run.json`` (each session's command, code version,
machine and settings) and, once evaluated, ``eval.json`` (``dino eval --out``).
"""
from __future__ import annotations

import json
import shlex
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cli.presets import PRESETS
from cli.services import SERVICES
from cli.flags import flag_value

# Settings that say how a run was carried out, not what was trained: they do not name a
# configuration.
NOT_CONFIG = {"router", "credentials", "run", "runs_dir", "resume", "seed", "id", "device",
              "torch_threads", "log_interval_s", "checkpoint_every", "checkpoint_interval_s",
              "snapshot_interval_s", "stats_interval_s", "total_env_steps", "prefetch",
              "batches_per_request", "transport", "max_steps", "shm_mb"}
EVAL_FILE = "eval.json"
# dino up's flags that end a run by themselves, and how a budget reads.
BUDGET_FLAGS = {"--total-env-steps": "{:,} env steps", "--duration-s": "{:,} s"}


def _jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def changes(settings: dict, reference: dict) -> dict:
    """The configuration settings of a run (``run.json``'s, every service's) that differ from
    ``reference``, by name (a name two services share, such as ``n_actions``, once)."""
    merged = {**settings.get("actor-0", {}), **settings.get("replay", {}), **settings.get("learner", {})}
    return {name: value for name, value in sorted(merged.items())
            if name not in NOT_CONFIG and reference.get(name) != value}


def seed_std(values) -> float:
    """The sample standard deviation over seeds (n - 1 below the line, so that the spread of
    two or three seeds is not understated); 0 for a single value."""
    v = np.asarray(values, float)
    return float(v.std(ddof=1)) if len(v) > 1 else 0.0


def defaults() -> dict:
    """Every service's own defaults: the best configuration (the ``best`` preset)."""
    return {f: v for name in ("replay", "learner", "actor") for f, v in _defaults(name).items()}


def config_label(settings: dict, preset: str) -> str:
    """A configuration's name: its algorithm, then each setting that differs from the
    paper's (the paper's own hyperparameters are the reference every label is read against)
    or from its own preset's (so that an ablation back at the paper's value still names it)."""
    diffs = changes(settings, {**defaults(), **PRESETS.get(preset, {})})
    diffs.update(changes(settings, {**defaults(), **PRESETS["paper"]}))
    diffs = dict(sorted(diffs.items()))
    algo = diffs.pop("algo", PRESETS["paper"]["algo"])
    return ", ".join([algo, *(name if value is True else f"{name}={value}"
                             for name, value in diffs.items())])


def _defaults(service: str) -> dict:
    import dataclasses
    return dataclasses.asdict(SERVICES[service].settings())


@dataclass
class Run:
    name: str
    path: Path
    metrics: list[dict]
    episodes: list[dict]
    sessions: list[dict]
    evaluation: dict | None
    label: str = ""
    seed: int = 0
    preset: str = ""
    changes: dict = field(default_factory=dict)  # settings that differ from the best's (defaults)
    wall: np.ndarray = field(default_factory=lambda: np.zeros(0))  # training seconds at each row

    @classmethod
    def load(cls, path: str | Path) -> "Run":
        path = Path(path)
        metrics = _jsonl(path / "metrics.jsonl")
        if not metrics:
            raise ValueError(f"{path}: no metrics.jsonl rows; is this a run folder?")
        record = json.loads((path / "run.json").read_text()) if (path / "run.json").is_file() \
            else {"sessions": []}
        sessions = record["sessions"]
        settings = sessions[0]["settings"] if sessions else {}
        evaluation = json.loads((path / EVAL_FILE).read_text()) if (path / EVAL_FILE).is_file() else None
        preset = sessions[0].get("preset", "?") if sessions else "?"
        run = cls(path.name, path, metrics, _jsonl(path / "episodes.jsonl"), sessions, evaluation,
                  label=config_label(settings, preset) if settings else path.name,
                  seed=settings.get("learner", {}).get("seed", 0), preset=preset,
                  changes=changes(settings, defaults()) if settings else {})
        # Training time is the sum of the log windows: the gaps between resumed sessions,
        # when nothing ran, do not count.
        run.wall = np.cumsum([r["window_s"] for r in metrics])
        return run

    def column(self, key: str) -> np.ndarray:
        return np.array([np.nan if r.get(key) is None else r[key] for r in self.metrics], float)

    @property
    def env_steps(self) -> int:
        return int(self.metrics[-1]["env_steps"])

    @property
    def wall_s(self) -> float:
        return float(self.wall[-1])

    def episode_wall(self) -> np.ndarray:
        """Training seconds at which each episode arrived (from the rows around it)."""
        times = np.array([r["time"] for r in self.metrics])
        return np.interp([e["time"] for e in self.episodes], times, self.wall)

    def scores(self) -> np.ndarray:
        return np.array([e["score"] for e in self.episodes], float)

    def epochs(self, size: int = 10) -> np.ndarray:
        """Mean score of each consecutive ``size`` episodes (the paper's "epoch")."""
        s = self.scores()
        n = len(s) // size
        return s[:n * size].reshape(n, size).mean(axis=1) if n else np.zeros(0)

    def budget(self) -> str:
        """The budget each session's command gave it (``BUDGET_FLAGS``), sessions in turn;
        "none" for a session stopped by hand."""
        told = []
        for session in self.sessions:
            args = shlex.split(session.get("command", ""))
            flags = [fmt.format(int(float(value))) for flag, fmt in BUDGET_FLAGS.items()
                     if (value := flag_value(args, flag)) is not None]
            told.append(" and ".join(flags) or "none")
        return ", then ".join(told) or "unknown"

    def best_episode(self) -> dict | None:
        return max(self.episodes, key=lambda e: e["score"]) if self.episodes else None


def group(runs: list[Run]) -> dict[str, list[Run]]:
    """Runs by configuration, in the order first seen; seeds of one configuration together."""
    out: dict[str, list[Run]] = {}
    for run in runs:
        out.setdefault(run.label, []).append(run)
    return out


def run_folders(paths: list[str]) -> list[Path]:
    """Each path that is a run folder, and the run folders inside each that is not (in name
    order; a folder there without metrics.jsonl, such as results/best, is no run)."""
    out = []
    for path in map(Path, paths):
        inside = sorted(p.parent for p in path.glob("*/metrics.jsonl"))
        out += inside if inside and not (path / "metrics.jsonl").exists() else [path]
    return out
