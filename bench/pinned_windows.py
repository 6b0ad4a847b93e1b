"""The pinned comparison: the ServiceStack and the baseline's loops up at once on the same
CPUs, running in turn in short windows, the other paused whole with SIGSTOP, so that the
machine's drift in speed falls on both alike."""
from __future__ import annotations

import time

from .baseline_loops import BaselineLoops
from .pipeline_figures import Figures, env_steps_per_s_from_statuses, rates_within_window
from .service_stack import ServiceStack

# The windows are short enough for the paused stack to miss nothing: paused for a baseline
# window (SETTLE_S + BASELINE_WINDOW_S), under the 5 s the learner's requests for batches
# wait for a reply and the 10 s of Zenoh's lease. Each window's figures start SETTLE_S after
# it resumes; the learner logs a row, its counters, every ROW_INTERVAL_S.
SETTLE_S = 0.5
BASELINE_WINDOW_S = 3.5
STACK_WINDOW_S = 4.0
KEEP_UP_S = 8.0  # through the stack's warm-up, the longest the loops stay paused
ROW_INTERVAL_S = "1"


def interleaved_windows(n: int, cycles: int,
                        warmup_timeout_s: float) -> tuple[list[Figures], list[Figures]]:
    """A baseline window, then ``cycles`` times a distributed window and a baseline window;
    the baseline windows' Figures (BaselineLoops.span()) and the distributed windows'
    (rates_within_window(), with the env steps from the actors' statuses).
    The loops start first, alone (browsers starting beside running actors can time out),
    and run for SETTLE_S every KEEP_UP_S through the stack's warm-up: a browser paused
    through all of it would miss its step timeout. From the first baseline window on, the
    actor loops act with the newest weights the stack's actors took and their epsilon
    (ServiceStack.listen()): a trained policy plays longer episodes, into a faster game
    whose frames cost the browser more, so both layouts must play the same one."""
    with BaselineLoops(n, learner=True, pinned=True, follow=True) as loops:
        loops.pause()
        with ServiceStack(n, pinned=True, log_interval_s=ROW_INTERVAL_S) as stack:
            followed = [None]

            def baseline_window(seconds: float = BASELINE_WINDOW_S) -> Figures:
                stack.pause()
                if stack.weights is not followed[0]:  # the actors' newest, since listen()
                    followed[0] = stack.weights
                    loops.follow(stack.weights, stack.epsilon)
                loops.resume()
                time.sleep(SETTLE_S)
                figures = loops.span(seconds)
                loops.pause()
                stack.resume()
                return figures

            kept_up = [time.monotonic()]

            def keep_loops_up() -> None:
                time.sleep(0.5)
                if time.monotonic() - kept_up[0] > KEEP_UP_S:
                    baseline_window(0.0)
                    kept_up[0] = time.monotonic()

            stack.warm_up(warmup_timeout_s, keep_loops_up)
            stack.listen()

            baselines, windows = [baseline_window()], []
            for _ in range(cycles):
                since = time.time() + SETTLE_S
                time.sleep(SETTLE_S + STACK_WINDOW_S)
                windows.append((since, time.time()))
                if not stack.alive():
                    raise RuntimeError("a service of the stack exited")
                baselines.append(baseline_window())
            time.sleep(2 * float(ROW_INTERVAL_S))  # the last window's rows are written
            rows = stack.rows()
            return baselines, [rates_within_window(rows, since, until)._replace(
                env_steps_per_s=env_steps_per_s_from_statuses(stack.statuses, n, since, until))
                for since, until in windows]
