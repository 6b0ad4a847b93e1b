"""dino report on small run folders built here: every number in it comes from their files."""
import dataclasses
import json
import re

from cli.main import main as dino
from cli.presets import PRESETS
from cli.services import SERVICES


def main(argv: list[str]) -> int:
    """``dino report ARGV``."""
    return dino(["report", *argv])


def _settings(preset: str, algo: str, seed: int, replay=None, **learner) -> dict:
    """Every service's settings as dino up records them, under a preset."""
    s = {}
    for name, key in (("replay", "replay"), ("learner", "learner"), ("actor", "actor-0")):
        fields = dataclasses.asdict(SERVICES[name].settings())
        s[key] = {k: PRESETS[preset].get(k, v) for k, v in fields.items()}
    s["learner"].update(algo=algo, seed=seed, **learner)
    s["replay"].update(seed=seed, **(replay or {}))
    return s


def _run(root, name, algo, seed, best_score, n_episodes=40, eval_mean=None, windows=10,
         preset=None, replay=None, capped=0, budget="", **learner):
    """A run of ``windows`` log windows of 10 s, ``n_episodes`` episodes, its best one known."""
    d = root / name
    d.mkdir()
    rows = [{"time": 1000.0 + 10 * i, "window_s": 10.0, "env_steps": 1000 * (i + 1),
             "env_steps_per_s": 100.0, "updates": 50 * (i + 1), "updates_per_s": 5.0,
             "samples_per_insert": 1.0} for i in range(windows)]
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    episodes = []
    for i in range(n_episodes):
        score = best_score if i == n_episodes // 2 else 50 + i
        episodes.append({"time": 1000.0 + 10 * windows * i / n_episodes, "env_steps": 250 * (i + 1),
                         "actor": "actor-0", "score": score, "length": 20 + i, "truncated": False,
                         "speed": 6.0 + i / 10, "obstacle": "CACTUS_SMALL" if i % 2 else "PTERODACTYL_75"})
    (d / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in episodes))
    preset = preset or ("paper" if not learner else "best")
    (d / "run.json").write_text(json.dumps({"sessions": [{
        "command": f"dino up --algo {algo} --seed {seed} {budget}".strip(), "preset": preset, "git_commit": "abc",
        "machine": {"cpu": "test"}, "started": "2026-12-16",
        "settings": _settings(preset, algo, seed, replay, **learner)}]}))
    if eval_mean is not None:
        results = [{"score": eval_mean + d_, "steps": 100, "truncated": i < capped, "speed": 9.0,
                    "obstacle": "CACTUS_LARGE"} for i, d_ in enumerate((-10, 10))]
        (d / "eval.json").write_text(json.dumps({
            "score_mean": eval_mean, "score_std": 10.0, "score_max": eval_mean + 10,
            "score_min": eval_mean - 10, "episodes": 2, "truncated": capped,
            "results": results}))
    return d


def test_report_from_run_folders(tmp_path):
    runs = [_run(tmp_path, "dqn-0", "dqn", 0, 900, eval_mean=500),
            _run(tmp_path, "dqn-1", "dqn", 1, 1100, eval_mean=700),
            _run(tmp_path, "ddqn-0", "ddqn", 0, 3000, eval_mean=2000),
            _run(tmp_path, "ddqn-1", "ddqn", 1, 3200, eval_mean=2200),
            _run(tmp_path, "esarsa-0", "esarsa", 0, 400, n_episodes=30),
            _run(tmp_path, "best-0", "ddqn", 0, 9000, n_step=5)]
    # How a run was carried out (its credentials, its router) names no configuration.
    record = json.loads((runs[3] / "run.json").read_text())
    record["sessions"][0]["settings"]["learner"].update(
        credentials="runs/ddqn-1/secrets/learner", router="tcp/10.0.0.2:7447")
    (runs[3] / "run.json").write_text(json.dumps(record))
    out = tmp_path / "results"
    assert main([str(r) for r in runs] + ["--out", str(out)]) == 0
    md = (tmp_path / "results.md").read_text()
    for png in ("score.png", "figure3.png", "figure4.png", "figure5.png", "throughput.png"):
        assert (out / png).stat().st_size > 1000, png
        assert f"(results/{png})" in md
    table = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
             for line in md.splitlines() if line.startswith("| ") and "configuration" not in line}
    # dqn: max scores 900 and 1100 at episode 20 (env steps 250 * 21), evals 500 and 700.
    assert table["dqn"][:5] == ["2", "paper", "5,250 ± 0", "1,000 ± 141", "40 ± 0"]
    assert table["dqn"][8:11] == ["600 ± 141", "10 ± 0", "710"]
    assert table["ddqn"][:2] == ["2", "paper"]
    best = next(label for label in table if label.startswith("ddqn, ") and "n_step=5" in label)
    assert table[best][3] == "9,000" and table[best][1] == "best"
    assert table["esarsa"][4] == "30" and table["esarsa"][8] == "-"
    # The paper's comparison, answered from the seeds' spread.
    assert re.search(r"DDQN beats DQN\?\*\* greedy evaluation mean: dqn 600 ± 141 \(2 seeds\), "
                     r"ddqn 2,100 ± 141 \(2 seeds\): ddqn is higher, by more than the seeds' spread", md)
    assert "Expected SARSA lags DQN?** best training score" in md
    # Each run names the code it ran.
    assert "| dqn-0 | dqn | 0 | abc | 10,000 | 1.7 |" in md
    # Where agents die, counted from the episodes.
    assert "| dqn-0 | greedy eval | 2 | 2 crashes, 0 truncated | CACTUS_LARGE 2 | 9.00 |" in md


def test_one_seed_each_decides_nothing(tmp_path):
    runs = [_run(tmp_path, "dqn-0", "dqn", 0, 900, eval_mean=500),
            _run(tmp_path, "ddqn-0", "ddqn", 0, 3000, eval_mean=2000)]
    assert main([str(r) for r in runs] + ["--out", str(tmp_path / "results")]) == 0
    md = (tmp_path / "results.md").read_text()
    assert ("greedy evaluation mean: dqn 500 (1 seed), ddqn 2,000 (1 seed): ddqn is higher, but "
            "one seed has no spread to judge the difference by: undecided") in md
    assert "seeds' spread" not in md


def test_ablations_beside_the_best_configuration_at_equal_training_time(tmp_path):
    runs = [_run(tmp_path, "best-0", "ddqn", 0, 9000, eval_mean=5000, preset="best"),
            _run(tmp_path, "best-1", "ddqn", 1, 9500, eval_mean=5200, preset="best"),
            _run(tmp_path, "two-0", "ddqn", 0, 4000, eval_mean=3000, n_actions=2,
                 budget="--total-env-steps 10000"),
            _run(tmp_path, "two-1", "ddqn", 1, 4200, eval_mean=3400, n_actions=2,
                 budget="--total-env-steps 10000"),
            _run(tmp_path, "spi4-0", "ddqn", 0, 8000, eval_mean=5100, windows=5,
                 preset="best", replay={"samples_per_insert": 4.0}, budget="--duration-s=50"),
            _run(tmp_path, "paper-0", "dqn", 0, 900, eval_mean=500)]
    assert main([str(r) for r in runs] + ["--out", str(tmp_path / "results")]) == 0
    md = (tmp_path / "results.md").read_text()
    section = md.split("## Ablations of the best configuration")[1].split("\n## ")[0]
    # Each setting changed alone, in a table of its own beside the best configuration's runs;
    # 10 windows of 10 s each: 100 s of training, 10,000 env steps.
    assert ("| n_actions=3 (the best configuration) | 2 | 10,000 ± 0 | 1.7 ± 0.0 | 9,250 ± 354 | "
            "5,100 ± 141 | 10 ± 0 | 5,210 | 0 of 4 | 10,000 ± 0 |") in section
    assert "| n_actions=2 | 2 | 10,000 ± 0 | 1.7 ± 0.0 | 4,100 ± 141 | 3,200 ± 283 |" in section
    assert ("- **n_actions=2** against the best configuration, greedy evaluation mean: 3,200 ± 283 "
            "against 5,100 ± 141: n_actions=2 is lower, by more than the seeds' spread.") in section
    # The replay ratio's run trained 50 s: the best's runs are read after 50 s too (5,000 env
    # steps; episodes 0-16 of 40 had arrived, the last 10 scored 57-66).
    assert "env steps after 0.8 min | score after 0.8 min (last 10 episodes) |" in section
    assert ("| samples_per_insert=2.0 (the best configuration) | 2 | 10,000 ± 0 | 1.7 ± 0.0 | "
            "9,250 ± 354 | 5,100 ± 141 | 10 ± 0 | 5,210 | 0 of 4 | 5,000 ± 0 | 62 ± 0 |") in section
    assert ("samples_per_insert=4.0** against the best configuration, greedy evaluation mean: "
            "5,100 against 5,100 ± 141: samples_per_insert=4.0 is equal, but one seed has no spread "
            "to judge the difference by: undecided until each has 2 seeds or more.") in section
    assert ("score after 0.8 min of training: 84 against 62 ± 0: samples_per_insert=4.0 is "
            "higher, but one seed") in section
    # Each side's budget, read from its runs' commands (the best's runs were given none).
    assert ("Budgets, from each run's command: n_actions=3 (the best configuration): none (2 "
            "runs); n_actions=2: 10,000 env steps (2 runs).") in section
    assert "samples_per_insert=4.0: 50 s (1 run)." in section
    assert "paper-0" not in section and "dqn" not in section.replace("ddqn", "")
    # An ablation back at the paper's value still names it (against its own preset's).
    labels = [line.split("|")[1].strip() for line in md.split("## Table 1")[1].split("\n## ")[0]
              .splitlines() if line.startswith("| ddqn")]
    assert any("n_actions=2" in label for label in labels), labels
    assert any("n_actions=3" in label for label in labels), labels


def test_the_goal_per_seed_of_the_best_configuration_and_over_its_seeds(tmp_path):
    runs = [_run(tmp_path, "best-0", "ddqn", 0, 90000, eval_mean=38000, preset="best", capped=2),
            _run(tmp_path, "best-1", "ddqn", 1, 9500, eval_mean=8000, preset="best"),
            _run(tmp_path, "two-0", "ddqn", 0, 4000, eval_mean=3000, n_actions=2),
            _run(tmp_path, "paper-0", "dqn", 0, 900, eval_mean=500)]
    assert main([str(r) for r in runs] + ["--out", str(tmp_path / "results")]) == 0
    md = (tmp_path / "results.md").read_text()
    section = md.split("## The goal: a greedy mean of 10,000 within 2 hours of training")[1]
    section = section.split("\n## ")[0]
    # Only the best configuration's own runs (no ablation, no other preset), each judged.
    assert "| best-0 | 0 | 1.7 | 38,000 | 37,990 | 38,010 | 2 of 2 | reached |" in section
    assert "| best-1 | 1 | 1.7 | 8,000 | 7,990 | 8,010 | 0 of 2 | short by 2,000 |" in section
    assert "two-0" not in section and "paper-0" not in section
    assert ("Over 2 seeds: a greedy mean of 23,000 ± 21,213, reached; the weakest seed's 8,000, "
            "short by 2,000.") in section
    assert "their mean is a lower bound" in section


def test_no_ablations_without_the_best_configuration_s_own_runs(tmp_path):
    runs = [_run(tmp_path, "two-0", "ddqn", 0, 4000, eval_mean=3000, n_actions=2)]
    assert main([str(r) for r in runs] + ["--out", str(tmp_path / "results")]) == 0
    assert "No ablations yet" in (tmp_path / "results.md").read_text()


def test_report_rejects_a_folder_that_is_no_run(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "no metrics.jsonl" in capsys.readouterr().err


def test_the_readme_table_is_rewritten_from_the_runs(tmp_path, capsys):
    runs = [_run(tmp_path, "dqn-0", "dqn", 0, 900, eval_mean=500),
            _run(tmp_path, "dqn-1", "dqn", 1, 1100, eval_mean=700)]
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n<!-- results -->\n| stale | row |\n<!-- /results -->\n\nafter\n")
    (tmp_path / "best").mkdir()  # a folder beside the runs that is no run: passed over
    assert main([str(tmp_path), "--out", str(tmp_path / "results"), "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "stale" not in text and text.endswith("<!-- /results -->\n\nafter\n")
    assert "| dqn | paper | 2 | 10,000 ± 0 | 1.7 ± 0.0 | 1,000 ± 141 | 600 ± 141, 710, 0 of 4 |" in text
    # A file without the block is refused, and keeps what it says.
    readme.write_text("no block\n")
    assert main([str(r) for r in runs] + ["--out", str(tmp_path / "results"),
                                          "--readme", str(readme)]) == 2
    assert "no <!-- results -->" in capsys.readouterr().err and readme.read_text() == "no block\n"


def test_what_the_replay_held_around_the_first_long_episode(tmp_path):
    """Reconstructed from the episodes: a FIFO of the run's capacity, the game's speed by step
    measured from the episodes' ends."""
    from report.collapse import first_collapse, speed_curve, top_speed_step
    from report.results import Run

    d = _run(tmp_path, "r", "ddqn", 0, 100, replay={"capacity": 1_000}, dueling=True)
    # Speed 6 at step 0, +0.01 a step, top speed 8 from step 200; then a 40,000-step
    # episode and thirteen short ones. Both the long one and the first short one were cut short
    # by an evaluation round (truncated): the long one counts, the short one cannot tell.
    lengths = [100, 150, 200, 300] * 3 + [40_000, 3] + [50] * 12
    episodes = [{"time": 1000.0 + i, "env_steps": 0, "actor": "actor-0", "score": 1,
                 "length": n, "truncated": n in (3, 40_000), "speed": min(8.0, 6.0 + 0.01 * n),
                 "obstacle": "cactusSmall"} for i, n in enumerate(lengths)]
    (d / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in episodes))
    run = Run.load(d)
    curve = speed_curve(run.episodes)
    assert top_speed_step(curve) == 200 and curve[150] == 7.5
    c = first_collapse(run)
    assert (c.index, c.length, c.next_lengths) == (12, 40_000, [50] * 10)
    # Before it: the newest 1,000 steps are episodes of 300, 200, 150, 100 and the last 250
    # steps of a 300.
    assert c.before.transitions == 1_000
    assert c.before.below_top == (200 + 200 + 150 + 100 + 150) / 1_000
    # After it: its last 1,000 steps, all at top speed.
    assert (c.after.below_top, c.after.mean_speed) == (0.0, 8.0)
    assert c.next_median == 50 and c.holds is False
    assert main([str(d), "--out", str(tmp_path / "out")]) == 0
    assert "| r | 1,000 | 12, 40,000 | 80.0%, 0.0% | 8.00 | 50 (50-50) | **no** |" \
        in (tmp_path / "out.md").read_text()


def _rounds(d, answered):
    """Write evaluation rounds (number, at the row's index, score mean, episodes at the cap of
    5) into the run's metrics: each row repeats the newest round answered before it."""
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    for row in rows:
        done = [a for a in answered if 1000.0 + 10 * a[1] <= row["time"]]
        row.update(dict.fromkeys(("eval_round", "eval_time", "eval_score_mean", "eval_at_cap",
                                  "eval_episodes", "eval_max_steps")))
        if done:
            number, at, mean, cap = done[-1]
            row.update(eval_round=number, eval_time=1000.0 + 10 * at, eval_score_mean=mean,
                       eval_at_cap=cap, eval_episodes=5, eval_max_steps=10_000)
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_evaluation_while_training_rounds_and_the_time_to_solve(tmp_path):
    from report.evaluations import rounds, table, time_to_solve
    from report.results import Run

    d = _run(tmp_path, "eval-0", "ddqn", 0, 900, windows=12, preset="best", eval_mean=30_000)
    _rounds(d, [(1, 3.0, 400.0, 0), (2, 5.0, 9_000.0, 3), (3, 8.0, 12_786.0, 5)])
    run = Run.load(d)
    got = rounds(run)
    assert [r.number for r in got] == [1, 2, 3]
    assert [r.training_s for r in got] == [40.0, 60.0, 90.0]  # the rows' training clock
    assert time_to_solve(run) == 90.0
    text = table([run])
    assert "| eval-0 | 0 | 3 | 10,000 | 12,786, 5 of 5 | 1.5 | 30,000 (final weights) |" in text
    assert "Median time to solve over 1 run(s): 1.5 min, within the target of 25 min." in text
    assert main([str(d), "--out", str(tmp_path / "out")]) == 0
    report = (tmp_path / "out.md").read_text()
    assert "## Evaluation while training" in report and "evaluation.png" in report


def test_the_seeds_of_the_default_configuration_against_their_targets(tmp_path, monkeypatch):
    """Each target's verdict over the seeds, by how much one is missed and where, and the
    shipped agent: the best seed by its own evaluation, its evaluated weights copied."""
    from proto.messages import encode
    from proto.network import QNetwork, to_weights
    from report import seeds

    runs = []
    for seed, (mean, capped, solved_at) in enumerate([(38_391, 2, 20.0), (21_000, 1, 190.0)]):
        d = _run(tmp_path, f"default-s{seed}", "ddqn", seed, 900, windows=200, preset="best",
                 eval_mean=mean, capped=capped)
        _rounds(d, [(1, 10.0, 500.0, 0), (2, solved_at, 12_786.0, 5)])
        # Seed 0's episodes after its long one are all cut short by evaluation rounds, late
        # enough to count.
        lengths = [100] * 5 + [40_000] + [(30_000 if seed == 0 else 900)] * 10
        (d / "episodes.jsonl").write_text("".join(json.dumps({
            "time": 1000.0 + i, "env_steps": 0, "actor": "actor-0", "score": 1, "length": n,
            "truncated": n == 30_000, "speed": 13.0, "obstacle": "CACTUS_SMALL"}) + "\n"
            for i, n in enumerate(lengths)))
        ev = json.loads((d / "eval.json").read_text())
        best = tmp_path / "runs" / d.name / "best"
        best.mkdir(parents=True)
        (best / "weights.msgpack").write_bytes(encode(to_weights(QNetwork(3), 40 + seed)))
        ev.update(policy=str(best), weights_version=40 + seed)
        (d / "eval.json").write_text(json.dumps(ev))
        runs.append(d)
    shipped = tmp_path / "shipped"
    monkeypatch.setattr(seeds, "BEST_AGENT", shipped)
    assert main([*map(str, runs), "--out", str(tmp_path / "out"), "--ship"]) == 0
    assert json.loads((shipped / "agent.json").read_text())["run"] == "default-s0"
    assert (shipped / "weights.msgpack").read_bytes() == \
        (tmp_path / "runs/default-s0/best/weights.msgpack").read_bytes()
    md = (tmp_path / "out.md").read_text()
    assert "| default-s0 | 0 | 33.3 | 38,391, 2 of 2 | 3.5 | 30,000 (10) | yes |" in md
    assert "| default-s1 | 1 | 33.3 | 21,000, 1 of 2 | 31.8 | 900 (10) | **no** |" in md
    assert "1 of 2 seeds (3 of the 5 seeds still to run)" in md
    assert "default-s1: short by 9,000 (1 of 2 episodes ended before the cap, at steps 100-100" in md
    assert "17.7 min over 2 seeds, met." in md
    assert "default-s1: 31.8 (by 25 min its best round had 0 of 5 at the cap, mean 500)." in md
    assert "default-s1: median 900, 4,100 short." in md
    assert "is default-s0's kept agent, v40" in md
    # Shipping again changes nothing; weights that are not the evaluated ones are refused.
    assert main([*map(str, runs), "--out", str(tmp_path / "out"), "--ship"]) == 0
    (shipped / "agent.json").unlink()
    (tmp_path / "runs/default-s0/best/weights.msgpack").write_bytes(encode(to_weights(QNetwork(3), 7)))
    assert main([*map(str, runs), "--out", str(tmp_path / "out"), "--ship"]) == 2
    assert not (shipped / "agent.json").exists()
