"""kill -9 of a replay that logs the chunks it stores: it comes back with its snapshot and its
log, and an actor's ChunkStream sends again what it had not seen acknowledged, so that every
chunk published is stored once."""
import signal
import threading
import time

from actor.chunks import ChunkStream, InsertCredit
from bench import game_frames
from conftest import dino, wait_for
from proto.keys import Keys
from proto.messages import ReplayStats, decode
from proto.transport import open_client

RUN = "rlog"
STEPS_PER_S = 1000  # an actor's pace, a few times over


def _publish(stream: ChunkStream, stop: threading.Event) -> None:
    frames = game_frames.load()
    total, step, start = len(frames["first"]), 0, time.monotonic()
    while not stop.is_set():
        i = step % total
        stream.add(frames["frames"][i], int(frames["first"][i]), int(frames["actions"][i]),
                   float(frames["rewards"][i]), int(frames["terminals"][i]), 0.05)
        step += 1
        time.sleep(max(0.0, start + step / STEPS_PER_S - time.monotonic()))
    stream.close()


def test_a_killed_replay_comes_back_with_its_log_and_the_actor_sends_the_rest_again(
        router_endpoint, tmp_path):
    keys = Keys(RUN)
    router = dino("router", "--listen", router_endpoint, "--auth", "off")
    replay_flags = ("replay", "--router", router_endpoint, "--run", RUN, "--runs-dir",
                    str(tmp_path), "--samples-per-insert", "0", "--resume", "auto")
    replay = dino(*replay_flags)
    procs = [router, replay]
    stop = threading.Event()
    try:
        with open_client(router_endpoint) as session:
            stats: list[ReplayStats] = []
            session.declare_subscriber(keys.replay_stats,
                                       lambda s: stats.append(decode(s.payload.to_bytes(), ReplayStats)))
            stream = ChunkStream(session, keys, "w-0", 32, lambda: 1,
                                 InsertCredit(session, keys, "w-0"), stop, 64 << 20)
            actor = threading.Thread(target=_publish, args=(stream, stop))
            actor.start()
            assert wait_for(lambda: stats and stats[-1].inserted > 3000, 60, 0.1), stats[-1:]
            old = stats[-1]
            replay.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            replay.communicate()
            heard = [s for s in stats if s.incarnation == old.incarnation]
            rate = max(b.inserted - a.inserted for a, b in zip(heard, heard[1:]))  # per second
            procs.append(replay := dino(*replay_flags))
            after = wait_for(lambda: next((s for s in stats if s.incarnation > old.incarnation),
                                          None), 60, 0.1)
            assert after, "no stats of the restarted replay"
            back_s = time.monotonic() - killed
            # Its snapshot (none yet: 600 s) and its log: at most a second of inserts lost.
            assert after.log["chunks"] > 0 and after.inserted_at_start > 0, after
            lost = heard[-1].inserted - after.inserted_at_start
            assert lost <= rate, (lost, rate)
            assert wait_for(lambda: stats[-1].inserted > after.inserted_at_start + 2000, 30, 0.1)
            stop.set()
            actor.join(30)
            published = stream.seq
            final = wait_for(lambda: (s := stats[-1]).actors.get("w-0", {}).get("last_seq") ==
                             published - 1 and s, 10, 0.1)
            assert final, (published, stats[-1].actors)
            s = final.streams
            print(f"figures: back in {back_s:.1f} s, {lost} transitions lost of {rate}/s, "
                  f"streams {s}, resent by the actor {stream.resent}")
            # Every chunk published is stored, once: what the log missed came again.
            assert (s["chunks"], s["lost"], s["duplicated"]) == (published, 0, 0), s
            assert stream.resent == s["recovered"] + s["resent"] and not stream.unacked
    finally:
        stop.set()
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=30)
