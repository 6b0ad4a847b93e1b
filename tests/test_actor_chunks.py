"""A real actor's chunks reach a replay on its host through the actor's shared memory."""
import signal

from conftest import dino, wait_for
from proto.keys import Keys
from proto.messages import TransitionChunk, decode
from proto.transport import SHM_THRESHOLD, open_client


def test_chunks_cross_to_a_local_replay_through_the_actors_shared_memory(router_endpoint, tmp_path):
    """A chunk of 32 steps (200 KB) is a reference to the actor's pool, forwarded by the
    router; the actor's first large messages go over TCP while Zenoh makes the pool, and a
    short chunk (an episode's end flushes one early) under the threshold always does."""
    run, keys = "ashm", Keys("ashm")
    router = dino("router", "--listen", router_endpoint, "--auth", "off")
    replay = dino("replay", "--router", router_endpoint, "--run", run, "--runs-dir", str(tmp_path),
                  "--samples-per-insert", "0", "--snapshot-interval-s", "0")
    actor = dino("actor", "--router", router_endpoint, "--run", run, "--id", "s-0")
    through_shm: list[bool] = []  # each chunk over the threshold: a reference to the pool?

    def on_chunk(sample) -> None:
        if len(sample.payload) >= SHM_THRESHOLD:
            through_shm.append(sample.payload.as_shm() is not None)
        assert decode(sample.payload, TransitionChunk).actor == "s-0"

    try:
        with open_client(router_endpoint) as session:
            session.declare_subscriber(keys.all_transitions, on_chunk)
            def after_first_through_shm() -> list[bool]:
                return through_shm[through_shm.index(True):] if True in through_shm else []

            assert wait_for(lambda: len(after_first_through_shm()) >= 5, 90, 0.2), \
                f"no chunk came through shared memory: {through_shm}"
            assert all(after_first_through_shm()), f"chunks went back to TCP: {through_shm}"
    finally:
        for proc in (actor, replay, router):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=30)
    assert actor.returncode == 0
