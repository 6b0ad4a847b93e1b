"""The report: ``<out>.md``, the paper's Table 1 with our additions, the paper's comparison
answered from the seeds' spread, what limited each run and where its agent dies, beside the
figures of ``plots.py`` in ``<out>/``; and the README's short table. Every number comes
from the run folders' files; none is typed in.
"""
from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import numpy as np

from cli.presets import DEFAULT

from . import collapse, evaluations, seeds
from .results import Run, defaults, group, seed_std

PAPER_ALGOS = ("dqn", "ddqn", "esarsa")
PAPER_DDQN = {"timesteps": 260_861, "max score": 2_800}
"""The paper's best run (its Table 1), beside ours in the README's short table."""
PAPER_TABLE_1 = ("| | Expected SARSA | DQN | DDQN |\n|---|---|---|---|\n"
                 f"| timesteps | 300,990 | 429,400 | {PAPER_DDQN['timesteps']:,} |\n"
                 f"| max score | 405 | 2,351 | {PAPER_DDQN['max score']:,} |\n"
                 "| episodes | 4,114 | 2,295 | 2,647 |\n"
                 "| avg episode length (steps) | 73.16 | 187.10 | 98.54 |")


GOAL_MEAN = 10_000
GOAL_TRAINING_S = 2 * 3600
"""The goal: the best configuration's greedy mean over the 20 seeded episodes, reached
within 2 hours of training on a 2-core machine."""
CAPPED = "Where evaluation episodes reach the step cap, their mean is a lower bound."


def _known(values) -> np.ndarray:
    """The values that are there: None and NaN left out."""
    return np.array([x for x in values if x is not None and np.isfinite(x)], float)


def _spread(values, digits: int = 0) -> str:
    v = _known(values)
    if not len(v):
        return "-"
    fmt = f"{{:,.{digits}f}}"
    return fmt.format(v.mean()) if len(v) == 1 else f"{fmt.format(v.mean())} ± {fmt.format(seed_std(v))}"


def _seeds(n: int) -> str:
    return f"{n} seed" + ("s" if n != 1 else "")


def run_summary(run: Run) -> dict:
    best = run.best_episode()
    lengths = [e["length"] for e in run.episodes]
    ev = run.evaluation or {}
    return {
        "timesteps_to_max": best["env_steps"] if best else None,
        "max_score": best["score"] if best else None,
        "episodes": len(run.episodes),
        "avg_length": float(np.mean(lengths)) if lengths else None,
        "wall_min": run.wall_s / 60,
        "env_steps": run.env_steps,
        "eval_mean": ev.get("score_mean"), "eval_std": ev.get("score_std"),
        "eval_max": ev.get("score_max"), "eval_capped": ev.get("truncated"),
        "eval_episodes": ev.get("episodes"),
    }


def _evaluation(summaries: list[dict]) -> dict | None:
    """The greedy evaluations of a configuration's seeds: mean and std over seeds, the best
    episode, and how many episodes the step cap ended; None without any."""
    evals = [x for x in summaries if x["eval_mean"] is not None]
    if not evals:
        return None
    return {"mean": _spread([x["eval_mean"] for x in evals]),
            "std": _spread([x["eval_std"] for x in evals]),
            "max": f"{max(x['eval_max'] for x in evals):,}",
            "capped": f"{sum(x['eval_capped'] for x in evals)} of "
                      f"{sum(x['eval_episodes'] for x in evals)}"}


def table_1(groups: dict[str, list[Run]]) -> str:
    rows = ["| configuration | seeds | preset | timesteps to max score | max score | episodes | "
            "avg episode length | wall time (min) | env steps | greedy eval mean | eval std | "
            "eval max | eval episodes at the cap |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, runs in groups.items():
        s = [run_summary(r) for r in runs]
        col = lambda k: [x[k] for x in s]  # noqa: E731
        ev = _evaluation(s)
        eval_cells = " | ".join(ev.values()) if ev else "- | - | - | -"
        rows.append(
            f"| {label} | {len(runs)} | {', '.join(sorted({r.preset for r in runs}))} | "
            f"{_spread(col('timesteps_to_max'))} | {_spread(col('max_score'))} | "
            f"{_spread(col('episodes'))} | {_spread(col('avg_length'), 1)} | "
            f"{_spread(col('wall_min'), 1)} | {_spread(col('env_steps'))} | {eval_cells} |")
    return "\n".join(rows)


README_BLOCK = re.compile(r"(<!-- results -->\n).*?(<!-- /results -->)", re.S)
"""Where ``--readme`` writes the short results table."""


def readme_table(groups: dict[str, list[Run]]) -> str:
    """The short table of the README: each configuration beside the paper's best."""
    rows = ["| configuration | preset | seeds | env steps | wall time (min) | training max score | "
            "greedy evaluation: mean, max, episodes at the cap |",
            "|---|---|---|---|---|---|---|",
            f"| the paper's DDQN, about 8 hours | - | 1 | {PAPER_DDQN['timesteps']:,} | - | "
            f"{PAPER_DDQN['max score']:,} | - |"]
    for label, runs in groups.items():
        s = [run_summary(r) for r in runs]
        ev = _evaluation(s)
        greedy = f"{ev['mean']}, {ev['max']}, {ev['capped']}" if ev else "-"
        rows.append(f"| {label} | {', '.join(sorted({r.preset for r in runs}))} | {len(runs)} | "
                    f"{_spread([x['env_steps'] for x in s])} | {_spread([x['wall_min'] for x in s], 1)} | "
                    f"{_spread([x['max_score'] for x in s])} | {greedy} |")
    return "\n".join(rows) + "\n"


def write_readme_table(runs: list[Run], readme: Path) -> None:
    text = readme.read_text()
    if not README_BLOCK.search(text):
        raise ValueError(f"{readme} has no <!-- results --> ... <!-- /results --> block to "
                         f"write the table into")
    table = readme_table(group(runs))
    readme.write_text(README_BLOCK.sub(lambda m: m.group(1) + table + m.group(2), text))


def per_run_table(runs: list[Run]) -> str:
    """Each run: what it reached and what limited it (medians over its log windows)."""
    rows = ["| run | configuration | seed | code | env steps | wall (min) | env steps/s | updates/s | "
            "samples per insert | max score | greedy eval mean (max) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        ev = r.evaluation
        greedy = f"{ev['score_mean']:,.0f} ({ev['score_max']:,})" if ev else "-"
        rows.append(
            f"| {r.name} | {r.label} | {r.seed} | {_commits(r)} | {r.env_steps:,} | {r.wall_s / 60:.1f} | "
            f"{np.nanmedian(r.column('env_steps_per_s')):.0f} | "
            f"{np.nanmedian(r.column('updates_per_s')):.1f} | "
            f"{_median_or_dash(r.column('samples_per_insert'))} | "
            f"{run_summary(r)['max_score'] or 0:,} | "
            f"{greedy} |")
    return "\n".join(rows)


def _commits(run: Run) -> str:
    """The code each session of a run ran (short commits; -dirty where it had changes)."""
    seen = []
    for session in run.sessions:
        commit = session.get("git_commit") or "?"
        short = commit[:7] + ("-dirty" if commit.endswith("-dirty") else "")
        if short not in seen:
            seen.append(short)
    return ", ".join(seen) or "?"


def _median_or_dash(values: np.ndarray) -> str:
    v = values[np.isfinite(values)]
    return f"{np.median(v):.2f}" if len(v) else "-"


def deaths_table(runs: list[Run], last: int = 100) -> str:
    """Where agents die: the obstacle and the game's speed at the end, in the greedy
    evaluation and in the last ``last`` training episodes."""
    rows = ["| run | where | episodes | ended by | crashed into (count) | speed at the end (median) |",
            "|---|---|---|---|---|---|"]
    for r in runs:
        sets = [("training, last %d" % last, r.episodes[-last:])]
        if r.evaluation and r.evaluation.get("results"):
            sets.insert(0, ("greedy eval", r.evaluation["results"]))
        for where, episodes in sets:
            if not episodes:
                continue
            crashes = Counter(e.get("obstacle") or "?" for e in episodes if not e["truncated"])
            capped = sum(e["truncated"] for e in episodes)
            speeds = [e.get("speed", 0.0) for e in episodes]
            rows.append(f"| {r.name} | {where} | {len(episodes)} | "
                        f"{sum(crashes.values())} crashes, {capped} truncated | "
                        f"{', '.join(f'{k} {v}' for k, v in crashes.most_common()) or '-'} | "
                        f"{np.median(speeds):.2f} |")
    return "\n".join(rows)


def paper_comparison(groups: dict[str, list[Run]]) -> str:
    """Does DDQN beat DQN, and does Expected SARSA lag, as the paper found? From the seeds."""
    have = {a: groups[a] for a in PAPER_ALGOS if a in groups}
    if "dqn" not in have or len(have) < 2:
        return "The paper's comparison needs runs of dqn and ddqn or esarsa with the paper preset."
    lines = []

    def stats(runs, key):
        return _known(run_summary(r)[key] for r in runs)

    for other, claim in (("ddqn", "DDQN beats DQN"), ("esarsa", "Expected SARSA lags DQN")):
        if other not in have:
            continue
        for key, what in (("eval_mean", "greedy evaluation mean"), ("max_score", "best training score")):
            a, b = stats(have["dqn"], key), stats(have[other], key)
            if not len(a) or not len(b):
                continue
            lines.append(f"- **{claim}?** {what}: dqn {_spread(a)} ({_seeds(len(a))}), "
                         f"{other} {_spread(b)} ({_seeds(len(b))}): {_verdict(a, b, other)}.")
    return "\n".join(lines)


def _verdict(a: np.ndarray, b: np.ndarray, other: str) -> str:
    """How ``other``'s values ``b`` compare with the reference's ``a``, judged by the seeds'
    spread."""
    higher = "higher" if b.mean() > a.mean() else "lower" if b.mean() < a.mean() else "equal"
    if min(len(a), len(b)) < 2:  # one seed has no spread: nothing to judge by
        return (f"{other} is {higher}, but one seed has no spread to judge the difference by: "
                f"undecided until each has 2 seeds or more")
    if abs(a.mean() - b.mean()) > seed_std(a) + seed_std(b):
        return f"{other} is {higher}, by more than the seeds' spread"
    return (f"the difference is within the seeds' spread: not distinguishable with "
            f"{min(len(a), len(b))} seeds")


def _at(run: Run, t: float) -> tuple[float, float]:
    """Env steps, and the mean score of the last 10 episodes, after ``t`` s of training."""
    steps = float(np.interp(t, run.wall, run.column("env_steps")))
    arrived = run.scores()[run.episode_wall() <= t]
    return steps, float(arrived[-10:].mean()) if len(arrived) else float("nan")


def ablations(runs: list[Run]) -> str:
    """The best configuration against its ablations: runs of the default preset that change
    one setting, beside the best configuration's own runs, over the whole run and after the
    same training time (the shortest run's), with each side's budgets."""
    best = [r for r in runs if r.preset == DEFAULT and not r.changes]
    changed: dict[str, dict] = {}
    for r in runs:
        if r.preset == DEFAULT and len(r.changes) == 1:
            (name, value), = r.changes.items()
            changed.setdefault(name, {}).setdefault(value, []).append(r)
    if not best or not changed:
        return ("No ablations yet: an ablation is a run of the default preset (the best "
                "configuration) with one setting changed, read beside the best configuration's "
                "own runs.")
    reference, parts = defaults(), []
    for name, values in changed.items():
        sides = [(f"{name}={reference[name]} (the best configuration)", best),
                 *((f"{name}={value}", rs) for value, rs in values.items())]
        t = min(r.wall_s for _, rs in sides for r in rs)
        rows = [f"| {name} | seeds | env steps | wall time (min) | max score | greedy eval mean "
                f"| eval std | eval max | eval episodes at the cap | env steps after {t / 60:.1f} "
                f"min | score after {t / 60:.1f} min (last 10 episodes) |",
                "|---|---|---|---|---|---|---|---|---|---|---|"]
        summaries, at = {}, {}
        for label, rs in sides:
            s = summaries[label] = [run_summary(r) for r in rs]
            ev = _evaluation(s)
            at[label] = [_at(r, t) for r in rs]
            rows.append(f"| {label} | {len(rs)} | {_spread([x['env_steps'] for x in s])} | "
                        f"{_spread([x['wall_min'] for x in s], 1)} | "
                        f"{_spread([x['max_score'] for x in s])} | "
                        f"{' | '.join(ev.values()) if ev else '- | - | - | -'} | "
                        f"{_spread([a[0] for a in at[label]])} | "
                        f"{_spread([a[1] for a in at[label]])} |")
        budgets = "; ".join(f"{label}: " + ", ".join(f"{b} ({n} run{'s' * (n > 1)})" for b, n in
                                                    Counter(r.budget() for r in rs).items())
                            for label, rs in sides)
        lines = ["\n".join(rows), f"Budgets, from each run's command: {budgets}."]
        base_label = sides[0][0]
        for label, _ in sides[1:]:
            for what, a, b in (
                    ("greedy evaluation mean", [x["eval_mean"] for x in summaries[base_label]],
                     [x["eval_mean"] for x in summaries[label]]),
                    (f"score after {t / 60:.1f} min of training", [x[1] for x in at[base_label]],
                     [x[1] for x in at[label]])):
                a, b = _known(a), _known(b)
                if len(a) and len(b):
                    lines.append(f"- **{label}** against the best configuration, {what}: "
                                 f"{_spread(b)} against {_spread(a)}: {_verdict(a, b, label)}.")
        parts.append("\n\n".join(lines))
    capped = any((r.evaluation or {}).get("truncated") for r in best)
    if capped:
        parts.append(CAPPED)
    return "\n\n".join(parts)


def goal(runs: list[Run]) -> str:
    """Each evaluated run of the best configuration (the default preset, nothing changed)
    against the goal, and its seeds' mean."""
    best = [r for r in runs if r.preset == DEFAULT and not r.changes and r.evaluation]
    if not best:
        return "No evaluated run of the best configuration yet."

    def verdict(mean: float, training_s: float) -> str:
        if training_s > GOAL_TRAINING_S:
            return f"trained longer than {GOAL_TRAINING_S / 3600:.0f} hours"
        return "reached" if mean >= GOAL_MEAN else f"short by {GOAL_MEAN - mean:,.0f}"

    rows = ["| run | seed | training (min) | greedy eval mean | min | max | episodes at the cap "
            "| the goal |", "|---|---|---|---|---|---|---|---|"]
    for r in best:
        ev = r.evaluation
        rows.append(f"| {r.name} | {r.seed} | {r.wall_s / 60:.1f} | {ev['score_mean']:,.0f} | "
                    f"{ev['score_min']:,} | {ev['score_max']:,} | {ev['truncated']} of "
                    f"{ev['episodes']} | {verdict(ev['score_mean'], r.wall_s)} |")
    means = _known(r.evaluation["score_mean"] for r in best)
    weakest = min(best, key=lambda r: r.evaluation["score_mean"])
    lines = ["\n".join(rows),
             f"Over {_seeds(len(means))}: a greedy mean of {_spread(means)}, "
             f"{verdict(means.mean(), max(r.wall_s for r in best))}; the weakest seed's "
             f"{weakest.evaluation['score_mean']:,.0f}, "
             f"{verdict(weakest.evaluation['score_mean'], weakest.wall_s)}."]
    if any(r.evaluation["truncated"] for r in best):
        lines.append(CAPPED)
    return "\n\n".join(lines)


def collapse_table(runs: list[Run]) -> str:
    """Each run around its first long training episode (``collapse.first_collapse``)."""
    rows = ["| run | replay capacity | first long episode: index, steps | replay below top "
            "speed: as it began, as it ended | mean speed held as it ended | next "
            f"{collapse.AFTER} episodes: median steps (min-max) | no collapse (median >= "
            f"{collapse.HOLDS:,}) |", "|---|---|---|---|---|---|---|"]
    tops = []
    for r in runs:
        c = collapse.first_collapse(r)
        if c is None:
            continue
        tops.append(collapse.top_speed_step(collapse.speed_curve(r.episodes)))
        nxt = c.next_lengths
        verdict = {True: "yes", False: "**no**", None: f"{len(nxt)} episodes followed"}[c.holds]
        rows.append(f"| {r.name} | {collapse.capacity_of(r):,} | {c.index}, {c.length:,} | "
                    f"{c.before.below_top:.1%}, {c.after.below_top:.1%} | "
                    f"{c.after.mean_speed:.2f} | "
                    f"{c.next_median or 0:,.0f} ({min(nxt, default=0):,}-{max(nxt, default=0):,}) "
                    f"| {verdict} |")
    if not tops:
        return f"No run of one actor had a training episode of {collapse.LONG:,} steps or more."
    return "\n\n".join([
        f"The first training episode of {collapse.LONG:,} steps or more in each run of one actor, "
        "and what the replay held around it, reconstructed from the run's episodes (a FIFO of "
        "its capacity, sampled uniformly: what it samples is what it holds). The game reaches "
        f"its top speed at step {min(tops):,}-{max(tops):,} of an episode (measured from the "
        "episodes' speed at their end). An episode cut short (by an evaluation round, or as the "
        f"run stopped) before {collapse.HOLDS:,} steps is not among the next {collapse.AFTER}: "
        "it cannot tell.", "\n".join(rows)])


def write_report(runs: list[Run], out: Path) -> Path:
    from . import plots

    out.mkdir(parents=True, exist_ok=True)
    groups = group(runs)
    figures = plots.draw_all(runs, groups, out)
    md = out.with_suffix(".md")
    rel = out.name
    parts = [
        "# Results",
        f"Regenerated by `dino report` from {len(runs)} run folder(s): "
        f"{', '.join(f'`{r.name}`' for r in runs)}. Every figure here comes from their "
        "`metrics.jsonl`, `episodes.jsonl`, `run.json` and `eval.json`; scores are the game's "
        "own. Configurations are named by their algorithm and every setting that differs from "
        "the paper's hyperparameters or from their own preset's; `±` is the sample standard "
        "deviation over seeds (n - 1).",
        "## Table 1: the paper's, with ours",
        "The paper's (about 8 hours per algorithm, real-time game):", PAPER_TABLE_1,
        "Ours (timesteps to max score: env steps when the best training episode ended):",
        table_1(groups),
        f"## The goal: a greedy mean of {GOAL_MEAN:,} within {GOAL_TRAINING_S // 3600} hours "
        "of training", goal(runs),
        "## The paper's comparison", paper_comparison(groups),
        "## Ablations of the best configuration", ablations(runs),
        "## Each run: how far it got, and what limited it", per_run_table(runs),
        "## Where the agent dies", deaths_table(runs),
        "## After a long episode", collapse_table(runs),
        "## Evaluation while training", evaluations.table(runs),
        f"## Learning that holds: {seeds.SEEDS} seeds of the default `dino up`", seeds.table(runs),
        "## Figures",
        *[f"![{title}]({rel}/{name})\n\n*{title}*" for name, title in figures],
    ]
    md.write_text("\n\n".join(parts) + "\n")
    return md
