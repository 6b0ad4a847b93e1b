"""dino bench replay's in-process side ends at any capacity (no service, no browser)."""
import multiprocessing as mp

import pytest


def _run(capacity: int, out) -> None:
    from bench.replay import in_process
    out.put(in_process(capacity, 8, 0.1))


@pytest.mark.parametrize("capacity", [500, 5000])
def test_the_in_process_fill_ends_though_the_ring_never_fills_to_its_capacity(capacity):
    # At these capacities the ring's sampleable size stays below the capacity (reset frames
    # are no transitions); a fill that waited for it never ended.
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    p = ctx.Process(target=_run, args=(capacity, out), daemon=True)
    p.start()
    p.join(timeout=60)
    alive = p.is_alive()
    if alive:
        p.kill()
    assert not alive, f"in_process({capacity}) did not end within 60 s"
    figures = out.get(timeout=5)
    assert figures["inserts_per_s"] > 0 and figures["samples_per_s"] > 0
