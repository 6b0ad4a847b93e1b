"""dino bench pipeline's spans: counters over the learner's metrics rows, after a warm-up
that waits for the replay's ring to fill, or within the windows in which the stack ran; its
ratios to the baselines around each run (pure logic: synthetic rows, no service); and the
baseline's loops, paused and resumed."""
import time

import pytest

from bench.baseline_loops import TABLE_CAPACITY, BaselineLoops, baseline_table
from bench.metrics_spans import measure_metrics_spans
from bench.pipeline_figures import (env_steps_per_s_from_statuses, keeps_of_surrounding_baselines,
                                    rates_within_window, steps_per_episode)
from replay.storage import FrameRing

FILLED_AT = 6  # the row at which the replay has inserted 1,000 transitions


def _rows(n_rows: int = 30) -> list[dict]:
    """One row a second: 2 actors alive from row 1, the learner training from row 3, the
    replay's inserted transitions reaching 1,000 at row FILLED_AT; 100 env steps a second
    before it, 400 after, so that a span's rate tells where it started; 2 episodes end a
    second."""
    rows, steps = [], 0
    for i in range(n_rows):
        steps += 100 if i <= FILLED_AT else 400
        rows.append({"time": 100.0 + i, "actors_alive": 2 if i else 0, "env_steps": steps,
                     "updates": max(0, 20 * (i - 2)), "transitions": 1000 * i // FILLED_AT,
                     "replay_sampled": max(0, 640 * (i - 2)), "batch_wait_s": 0.05 * i,
                     "episodes": 2 * i})
    return rows


def _growing(rows: list[dict]):
    """rows() as a live metrics file: one more row each time it is read."""
    shown = [0]

    def read() -> list[dict]:
        shown[0] = min(len(rows), shown[0] + 1)
        return rows[:shown[0]]

    return read


@pytest.mark.slow
def test_spans_start_once_the_replay_has_inserted_the_fill():
    spans = measure_metrics_spans(_growing(_rows()), 2, rounds=2, seconds=2.0,
                                  warmup_timeout_s=60, fill=1000)
    # From row 6 (not row 3, where the learner first trained): rows 6-8 and 8-10.
    assert [s.env_steps_per_s for s in spans] == [400.0, 400.0]
    assert [s.updates_per_s for s in spans] == [20.0, 20.0]
    # Sampled over inserted, per span.
    assert [s.samples_per_insert for s in spans] == [1280 / 333, 1280 / 333]
    assert [round(s.batch_wait_fraction, 6) for s in spans] == [0.05, 0.05]
    # 800 env steps, 4 episodes ended, per span.
    assert [s.steps_per_episode for s in spans] == [200.0, 200.0]


def test_without_a_fill_the_spans_start_when_the_learner_trains():
    spans = measure_metrics_spans(_growing(_rows()), 2, rounds=1, seconds=1.0,
                                  warmup_timeout_s=60)
    # Rows 3-4, the ring still filling.
    assert [(s.env_steps_per_s, s.updates_per_s) for s in spans] == [(100.0, 20.0)]


def test_the_baseline_table_is_written_through_as_the_fill_has_the_replay_write_it():
    table = baseline_table()
    assert table.ring.id_span[1] >= table.ring.slots == FrameRing.slots_for(TABLE_CAPACITY)
    # Full: what it holds short of its capacity are the episodes' reset frames.
    assert table.size >= 0.99 * TABLE_CAPACITY


def test_each_distributed_window_is_compared_with_the_baselines_on_both_sides():
    # A machine slowing steadily (baselines 100, 90, 80) and a distributed system that keeps
    # 0.95 of it: against the baseline before it alone, each run would seem to keep 0.90.
    keeps = keeps_of_surrounding_baselines
    assert keeps([100.0, 90.0, 80.0], [0.95 * 95, 0.95 * 85]) == [0.95, 0.95]
    assert keeps([10.0, 0.0, 0.0], [5.0, 5.0]) == [1.0]  # no baseline: no ratio
    with pytest.raises(ValueError, match="2 distributed windows need 3 baselines"):
        keeps([100.0, 90.0], [95.0, 85.0])


def test_steps_per_episode_counts_a_span_without_an_ended_episode_as_one():
    assert steps_per_episode(900, 3) == 300.0
    assert steps_per_episode(900, 0) == 900.0  # a lower bound: the episode is still going


def test_a_window_spans_the_first_and_last_rows_logged_inside_it():
    rows = _rows()
    # Rows 10-14 (times 110-114) lie inside: 400 env steps and 20 updates a second.
    window = rates_within_window(rows, since=109.5, until=114.5)
    assert (window.env_steps_per_s, window.updates_per_s,
            window.steps_per_episode) == (400.0, 20.0, 200.0)
    with pytest.raises(RuntimeError, match="logged 1 row"):
        rates_within_window(rows, since=109.5, until=110.5)


def test_a_window_counts_each_actors_env_steps_between_its_own_statuses():
    # Actor a: 100 env steps a second, statuses at 10.0-14.0; actor b: 50 a second, from 10.5.
    statuses = [(10.0 + t, "a", 1000 + 100 * t) for t in range(5)]
    statuses += [(10.5 + t, "b", 500 + 50 * t) for t in range(5)]
    rate = env_steps_per_s_from_statuses
    assert rate(statuses, 2, since=10.2, until=14.6) == 150.0  # a: 11-14, b: 10.5-14.5
    with pytest.raises(RuntimeError, match="1 of 2 actors"):
        rate(statuses, 2, since=10.2, until=11.6)  # a: 11.0 alone; b: 10.5, 11.5


@pytest.mark.slow
def test_a_paused_loop_does_no_work_until_it_is_resumed():
    with BaselineLoops(0, learner=True) as loops:
        loops.span(0.5)  # its first steps
        loops.pause()
        time.sleep(0.2)  # stopped as it is next scheduled
        before = loops.counts()
        time.sleep(1.0)
        assert loops.counts() == before
        loops.resume()
        assert loops.span(1.0).updates_per_s > 0


def test_the_baseline_actors_take_the_policy_they_are_given_to_follow():
    from actor.browser import BrowserMissing, check_installed
    from learner.settings import LearnerSettings
    from proto.messages import encode
    from proto.network import QNetwork, to_weights

    try:
        check_installed()
    except BrowserMissing as exc:
        pytest.skip(str(exc))
    net = QNetwork(3, dueling=LearnerSettings().dueling)
    with BaselineLoops(1, follow=True) as loops:
        assert loops.span(0.5).env_steps_per_s > 0
        assert loops.versions() == [0]  # the initial weights
        loops.pause()
        loops.follow(encode(to_weights(net, 7)), 0.05)
        loops.resume()
        assert loops.span(1.0).env_steps_per_s > 0
        assert loops.versions() == [7]


def test_the_results_give_each_figure_only_where_a_kind_measured_it():
    from bench.pipeline_figures import Figures, PipelineResults

    results = PipelineResults()
    results.add("solo", 2, [Figures(100.0, 0.0, 50.0), Figures(120.0, 0.0, 70.0)])
    results.add("no_training", 2, [Figures(90.0, 0.0, 60.0, 0.0, 0.0)] * 2)
    base, dist = Figures(100.0, 20.0, 50.0), Figures(95.0, 18.0, 50.0, 1.5, 0.1)
    results.add_pinned(2, [base, base], [dist])
    steps = results.table("env_steps_per_s")
    assert steps["solo"] == {"2": 110.0} and steps["compose"] is None
    # No updates where the learner took no gradient step; no replay, no samples per insert.
    assert results.table("updates_per_s")["solo"] is None
    assert results.table("updates_per_s")["no_training"] is None
    assert results.table("samples_per_insert") == {
        **dict.fromkeys(results.spans), "no_training": {"2": 0.0},
        "processes_pinned": {"2": 1.5}}
    assert results.keeps_per_cycle == {"env_steps": {"2": [0.95]}, "updates": {"2": [0.9]}}
    assert results.keeps_of_baseline() == {"env_steps": {"2": 0.95}, "updates": {"2": 0.9}}
    assert results.share("env_steps_per_s", "no_training", "solo") == {"2": 0.818}
