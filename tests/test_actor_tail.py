"""SIGTERM of an actor delivers its partial chunk: every frame it played reaches the replay."""
import re
import signal
import time

from conftest import dino, wait_for
from proto.keys import Keys
from proto.messages import ReplayStats, decode
from proto.transport import open_client


def test_sigterm_delivers_the_last_partial_chunk(router_endpoint, tmp_path):
    keys = Keys("tail")
    router = dino("router", "--listen", router_endpoint, "--auth", "off")
    replay = dino("replay", "--router", router_endpoint, "--run", "tail", "--runs-dir",
                  str(tmp_path), "--samples-per-insert", "0", "--snapshot-interval-s", "0")
    # Chunks of up to 1000 steps (an episode's end sends one early): the steps played since
    # the last one are the tail.
    actor = dino("actor", "--router", router_endpoint, "--run", "tail", "--id", "t-0",
                 "--chunk-steps", "1000")
    stats: list[ReplayStats] = []
    try:
        with open_client(router_endpoint) as session:
            session.declare_subscriber(keys.replay_stats,
                                       lambda s: stats.append(decode(s.payload.to_bytes(), ReplayStats)))
            assert wait_for(lambda: stats and stats[-1].inserted > 0, 60, 0.2), "no chunk arrived"
            time.sleep(1.5)  # well inside the next chunk
            actor.send_signal(signal.SIGTERM)
            out, _ = actor.communicate(timeout=30)
            assert actor.returncode == 0, out[-2000:]
            steps = int(re.search(r"stopping after (\d+) steps", out).group(1))
            # Every step is a transition (its frame follows the one before); reset frames
            # are not.
            expected = steps
            assert wait_for(lambda: stats[-1].inserted == expected, 10, 0.2), \
                f"stored {stats[-1].inserted} of {expected} transitions"
    finally:
        for proc in (actor, replay, router):
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
