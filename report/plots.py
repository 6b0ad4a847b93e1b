"""The report's figures (matplotlib, PNG), each drawn from run folders' data alone."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .results import Run, seed_std

GRID = 200  # points of a curve averaged over seeds


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt
    return plt


def _rolling(scores: np.ndarray, n: int = 10) -> np.ndarray:
    if len(scores) < n:
        return np.full(len(scores), np.nan)
    c = np.cumsum(np.insert(scores, 0, 0.0))
    out = np.full(len(scores), np.nan)
    out[n - 1:] = (c[n:] - c[:-n]) / n
    return out


def _band(ax, runs: list[Run], x_of, label: str) -> None:
    """Mean over seeds of the 10-episode mean score against x, the seeds' range shaded."""
    curves = []
    for r in runs:
        x, y = x_of(r), _rolling(r.scores())
        ok = np.isfinite(y)
        if ok.sum() >= 2:
            curves.append((x[ok], y[ok]))
    if not curves:
        return
    end = min(c[0][-1] for c in curves)
    grid = np.linspace(0, end, GRID)
    ys = np.array([np.interp(grid, x, y, left=np.nan) for x, y in curves])
    ok = ~np.isnan(ys).all(axis=0)  # where some seed has a value
    grid, ys = grid[ok], ys[:, ok]
    line, = ax.plot(grid, np.nanmean(ys, axis=0),
                    label=f"{label} ({len(curves)} seed{'s' * (len(curves) > 1)})")
    if len(curves) > 1:
        ax.fill_between(grid, np.nanmin(ys, axis=0), np.nanmax(ys, axis=0), alpha=0.2,
                        color=line.get_color())


def score_curves(groups: dict[str, list[Run]], path: Path) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
    for label, runs in groups.items():
        _band(axes[0], runs, lambda r: np.array([e["env_steps"] for e in r.episodes], float), label)
        _band(axes[1], runs, lambda r: r.episode_wall() / 60, label)
    axes[0].set_xlabel("env steps")
    axes[1].set_xlabel("training wall time (min)")
    for ax in axes:
        ax.set_ylabel("score, mean of 10 episodes")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def epochs(groups: dict[str, list[Run]], pair: tuple[str, str], path: Path, title: str) -> bool:
    """The paper's Figures 4 and 5: mean score per epoch (10 episodes) against epochs."""
    if not all(p in groups for p in pair):
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label in pair:
        per_seed = [r.epochs() for r in groups[label]]
        n = min(len(e) for e in per_seed)
        if n == 0:
            continue
        ys = np.array([e[:n] for e in per_seed])
        line, = ax.plot(np.arange(1, n + 1), ys.mean(axis=0),
                        label=f"{label} ({len(per_seed)} seeds)")
        if len(per_seed) > 1:
            ax.fill_between(np.arange(1, n + 1), ys.min(axis=0), ys.max(axis=0), alpha=0.2,
                            color=line.get_color())
    ax.set(xlabel="epoch (10 episodes)", ylabel="mean score per epoch", title=title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def budget_bars(groups: dict[str, list[Run]], path: Path) -> float:
    """The paper's Figure 3: max score and env steps of each configuration within a common
    wall-time budget (the shortest run's), mean over seeds; returns the budget in seconds."""
    plt = _pyplot()
    budget = min(r.wall_s for runs in groups.values() for r in runs)
    labels, scores, steps = [], [], []
    for label, runs in groups.items():
        s, t = [], []
        for r in runs:
            within = r.episode_wall() <= budget
            s.append(r.scores()[within].max() if within.any() else 0)
            t.append(np.interp(budget, r.wall, r.column("env_steps")))
        labels.append(label)
        scores.append((np.mean(s), seed_std(s)))
        steps.append((np.mean(t), seed_std(t)))
    fig, axes = plt.subplots(1, 2, figsize=(13, 0.6 * len(labels) + 2))
    y = np.arange(len(labels))
    for ax, values, what in ((axes[0], scores, "max score"), (axes[1], steps, "env steps")):
        ax.barh(y, [v[0] for v in values], xerr=[v[1] for v in values], capsize=3)
        ax.set_yticks(y, labels if ax is axes[0] else [""] * len(labels), fontsize=7)
        ax.set_xlabel(f"{what} within {budget / 60:.0f} min of training")
        ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return budget


def throughput(runs: list[Run], path: Path) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for r in runs:
        minutes = r.wall / 60
        for ax, key in zip(axes, ("env_steps_per_s", "updates_per_s", "samples_per_insert")):
            ax.plot(minutes, r.column(key), lw=0.8, label=r.name)
    for ax, what in zip(axes, ("env steps/s", "updates/s", "samples per insert")):
        ax.set_ylabel(what)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("training wall time (min); each point one learner log window")
    axes[0].legend(fontsize=6, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def evaluation_curves(runs: list[Run], path: Path) -> bool:
    """Each round's score mean against training time, a line per run; False: no rounds."""
    from .evaluations import rounds

    curves = [(r, rounds(r)) for r in runs]
    curves = [(r, rs) for r, rs in curves if rs]
    if not curves:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 4))
    for r, rs in curves:
        ax.plot([x.training_s / 60 for x in rs], [x.score_mean for x in rs], marker="o", ms=3,
                lw=1, label=f"{r.name} (seed {r.seed})")
        solved = [x for x in rs if x.solved]
        if solved:
            ax.scatter([solved[0].training_s / 60], [solved[0].score_mean], s=60, marker="*",
                       zorder=3, color=ax.lines[-1].get_color())
    ax.set_xlabel("training wall time (min)")
    ax.set_ylabel("evaluation round: score mean")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


def draw_all(runs: list[Run], groups: dict[str, list[Run]], out: Path) -> list[tuple[str, str]]:
    """Every figure; returns (file name, caption) of those drawn."""
    drawn = []
    score_curves(groups, out / "score.png")
    drawn.append(("score.png", "Score (mean of 10 episodes) against env steps and against "
                               "training wall time, every configuration; seeds' range shaded"))
    budget = budget_bars(groups, out / "figure3.png")
    drawn.append(("figure3.png", f"Figure 3: max score and env steps within a common budget "
                                 f"of {budget / 60:.0f} min of training, mean ± std over seeds"))
    if epochs(groups, ("dqn", "ddqn"), out / "figure4.png", "DQN vs DDQN"):
        drawn.append(("figure4.png", "Figure 4: score per epoch, DQN vs DDQN (paper preset)"))
    if epochs(groups, ("dqn", "esarsa"), out / "figure5.png", "DQN vs Expected SARSA"):
        drawn.append(("figure5.png", "Figure 5: score per epoch, DQN vs Expected SARSA (paper preset)"))
    if evaluation_curves(runs, out / "evaluation.png"):
        drawn.append(("evaluation.png", "Evaluation while training: each round's score mean "
                                        "against training wall time, per run; a star marks "
                                        "the first round with every episode at its cap"))
    throughput(runs, out / "throughput.png")
    drawn.append(("throughput.png", "Throughput over training: env steps/s, updates/s and "
                                    "samples per insert, per log window"))
    return drawn
