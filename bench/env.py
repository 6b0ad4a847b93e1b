"""``dino bench env``: observations per second of the game environment, and of one full
actor loop.

obs_per_s: ``env.step`` (act, K game frames, state and frame in one round trip, OpenCV
preprocessing, stack) for one browser, and for two browsers in parallel (two processes,
summed), per transport and K. The scripted policy plays (three actions) from a seeded
reset, so every round plays the same long episode (speed rising to 13, night mode) as a
good agent would; resets are part of the time.

actor loop: env.step + the actor's epsilon-greedy choice (its numpy forward pass of the
Q-network, actor/inference.py) + encoding a TransitionChunk every 32 steps and publishing
it over a Zenoh client session through a local router (its own process) to a subscriber
in another process; in the same run, alternating rounds choose with a plain torch forward
pass of the same network (one torch thread), the baseline.

``--variants``: what the page could return per step, measured in one browser: each
variant steps K frames and returns the state and the frame in one websocket round trip,
decoded and preprocessed in Python (the figures behind the encoding the harness uses).

Medians of ``--rounds`` runs of ``--seconds`` each; the final line is JSON.
"""
from __future__ import annotations

import argparse
import base64
import multiprocessing as mp
import statistics
import threading
import time

import numpy as np

from actor.browser import TRANSPORTS

from .common import emit, free_endpoint, median, spawn, stop


def _policy_loop(env, policy, seconds: float, seed: int) -> float:
    """Steps per second of ``env`` under ``policy`` for ``seconds``, resets included.

    Every run starts from the same seeded reset: the game plays the same trajectory in
    every round (stepped clock), so rounds differ only by the machine's noise.
    """
    obs, info = env.reset(seed=seed)
    n, start = 0, time.perf_counter()
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        n += 1
        if terminated or truncated:
            obs, info = env.reset()
        if n % 16 == 0 and time.perf_counter() - start >= seconds:
            return n / (time.perf_counter() - start)


def _env_worker(transport: str, ks: list[int], rounds: int, seconds: float, seed: int,
                barrier, results) -> None:
    """Measure every K ``rounds`` times in one browser; in step with the others via ``barrier``."""
    from actor.env import ChromeDinoEnv
    from actor.policies import ScriptedPolicy

    env = ChromeDinoEnv(n_actions=3, transport=transport)
    try:
        env.reset(seed=seed)
        policy = ScriptedPolicy(3)
        for k in ks:
            env.frame_skip = k
            for _ in range(rounds):
                if barrier is not None:
                    barrier.wait(timeout=120)
                results.put((k, _policy_loop(env, policy, seconds, seed)))
    finally:
        env.close()


def obs_per_s(transport: str, ks: list[int], rounds: int, seconds: float, browsers: int) -> dict:
    """{K: median over rounds of the summed obs/s of ``browsers`` browsers}."""
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    if browsers == 1:
        _env_worker(transport, ks, rounds, seconds, 1, None, results)
        rows = [results.get() for _ in range(len(ks) * rounds)]
    else:
        barrier = ctx.Barrier(browsers)
        procs = [ctx.Process(target=_env_worker, daemon=True,
                             args=(transport, ks, rounds, seconds, 1 + i, barrier, results))
                 for i in range(browsers)]
        for p in procs:
            p.start()
        rows = [results.get(timeout=300) for _ in range(len(ks) * rounds * browsers)]
        for p in procs:
            p.join(timeout=30)
    out = {}
    for k in ks:
        per_round = [r for kk, r in rows if kk == k]
        # The browsers run round i together (a barrier starts each round): sum them.
        sums = [sum(per_round[i * browsers:(i + 1) * browsers]) for i in range(rounds)]
        out[f"k{k}"] = {"median": median(sums), "rounds": [round(x, 1) for x in sums]}
    return out


def _count_chunks(router: str, key: str, ready, done, counts) -> None:
    """A subscriber in its own process: counts the chunks and steps it receives."""
    from proto.messages import TransitionChunk, decode
    from proto.transport import open_client

    received = {"chunks": 0, "steps": 0}

    def on_sample(sample) -> None:
        chunk = decode(sample.payload.to_bytes(), TransitionChunk)
        received["chunks"] += 1
        received["steps"] += len(chunk)

    with open_client(router) as session:
        session.declare_subscriber(key, on_sample)
        ready.set()
        done.wait(timeout=600)
        time.sleep(0.5)
    counts.put(received)


def actor_loop_steps_per_s(rounds: int, seconds: float, chunk_steps: int = 32) -> dict:
    """The actor's loop, as ``dino actor`` runs it: observe, choose, act, publish.

    Choosing is the actor's own ``EpsilonGreedy`` (epsilon 0.05, actor/inference.py); each round
    is followed by one that chooses with a plain torch forward pass of the same network
    instead (``torch_forward``), the baseline measured in the same run.
    """
    import torch

    from actor.chunks import ChunkStream
    from actor.env import ChromeDinoEnv
    from actor.service import EpsilonGreedy
    from proto.keys import Keys
    from proto.network import QNetwork
    from proto.transport import open_client

    torch.set_num_threads(1)
    router = free_endpoint()
    keys = Keys(f"bench-env-{int(time.time())}")
    key = keys.transitions("bench-0")
    ctx = mp.get_context("spawn")
    ready, done, counts = ctx.Event(), ctx.Event(), ctx.Queue()
    router_proc = spawn("router", "--listen", router, "--auth", "off")
    sub = ctx.Process(target=_count_chunks, args=(router, key, ready, done, counts), daemon=True)
    env = ChromeDinoEnv()
    rates: dict[str, list[float]] = {"actor": [], "torch_forward": []}
    splits: dict[str, list[dict]] = {"actor": [], "torch_forward": []}
    try:
        sub.start()
        if not ready.wait(timeout=60):
            raise RuntimeError("the subscriber did not connect to the router")
        policy = EpsilonGreedy(2, 0.05, np.random.default_rng(0))
        net = QNetwork(2).eval()  # the same layers in torch

        def torch_forward(obs: np.ndarray) -> int:
            if policy.rng.random() < policy.epsilon:
                return int(policy.rng.integers(2))
            with torch.no_grad():
                return int(net(torch.from_numpy(obs).unsqueeze(0)).argmax(dim=1))

        choosers = {"actor": policy.act, "torch_forward": torch_forward}
        with open_client(router) as session:
            # The actor's own chunking and publishing, with no rate limiter to ask.
            chunks = ChunkStream(session, keys, "bench-0", chunk_steps, lambda: 1, None,
                                 threading.Event())
            deadline = time.monotonic() + 10
            while not chunks.matching() and time.monotonic() < deadline:
                time.sleep(0.05)
            obs, _ = env.reset(seed=0)
            clock = time.perf_counter
            for _ in range(rounds):
                for name, choose in choosers.items():
                    n, start = 0, clock()
                    chunks.add(obs[-1], 1, 0, 0.0, 0, policy.epsilon)
                    t_choose = t_env = t_publish = 0.0
                    while n % 16 or clock() - start < seconds:
                        t0 = clock()
                        action = choose(obs)
                        t1 = clock()
                        obs, reward, terminated, truncated, _ = env.step(action)
                        t2 = clock()
                        chunks.add(obs[-1], 0, action, reward, int(terminated), policy.epsilon)
                        n += 1
                        if terminated or truncated:
                            chunks.flush()
                            obs, _ = env.reset()
                            chunks.add(obs[-1], 1, 0, 0.0, 0, policy.epsilon)
                        t_choose, t_env, t_publish = (t_choose + t1 - t0, t_env + t2 - t1,
                                                      t_publish + clock() - t2)
                    chunks.flush()
                    obs, _ = env.reset()
                    rates[name].append(n / (clock() - start))
                    split = {"choose": t_choose / n * 1e3, "env_step": t_env / n * 1e3,
                             "publish_and_resets": t_publish / n * 1e3}
                    splits[name].append(split)
                    print(f"  actor loop ({name}) round {len(rates[name])}: {rates[name][-1]:.1f} "
                          "steps/s; ms per step: " + ", ".join(f"{k} {v:.2f}" for k, v in split.items()),
                          flush=True)
            chunks.close()
            sent_steps = chunks.sent
        done.set()
        received = counts.get(timeout=30)
    finally:
        done.set()
        env.close()
        sub.join(timeout=10)
        stop(router_proc)

    def summary(name: str) -> dict:
        return {"median": median(rates[name]), "rounds": [round(x, 1) for x in rates[name]],
                "ms_per_step": {k: round(statistics.median(s[k] for s in splits[name]), 3)
                                for k in splits[name][0]}}

    return {**summary("actor"), "torch_forward": summary("torch_forward"),
            "ratio_to_torch_forward": round(median(rates["actor"]) / median(rates["torch_forward"]), 3),
            "steps_published": sent_steps, "steps_received": received["steps"]}


# What the page could return per step; each entry is (JS that returns [state, frame],
# Python that turns the frame into the (80, 80) observation). See --variants.
_VARIANT_JS = r"""
(() => {
  const r = Runner.getInstance(), ctx = r.canvasCtx;
  const b64 = (u8) => { let s = ''; for (let o = 0; o < u8.length; o += 8192)
    s += String.fromCharCode.apply(null, u8.subarray(o, o + 8192)); return btoa(s); };
  const bits = (x, y, w, h) => {
    const px = new Uint32Array(ctx.getImageData(x, y, w, h).data.buffer), n = (w * h) >> 3;
    const out = new Uint8Array(n);
    for (let o = 0, i = 0; o < n; o++, i += 8) out[o] = ((px[i] >>> 31) << 7) |
      ((px[i + 1] >>> 31) << 6) | ((px[i + 2] >>> 31) << 5) | ((px[i + 3] >>> 31) << 4) |
      ((px[i + 4] >>> 31) << 3) | ((px[i + 5] >>> 31) << 2) | ((px[i + 6] >>> 31) << 1) | (px[i + 7] >>> 31);
    return out;
  };
  const alpha = (x, y, w, h) => {
    const px = ctx.getImageData(x, y, w, h).data, out = new Uint8Array(w * h);
    for (let o = 0, i = 3; o < out.length; o++, i += 4) out[o] = px[i];
    return out;
  };
  window.__variant = {
    state_only: () => null,
    full_canvas_dense_bits: () => b64(bits(0, 0, 600, 150)),
    play_area_dense_bits: () => b64(bits(40, 0, 560, 140)),
    play_area_sparse_bits: () => __dino.frame(),
    play_area_alpha_bytes: () => b64(alpha(40, 0, 560, 140)),
    full_canvas_png: () => r.canvas.toDataURL('image/png'),
  };
  return true;
})()
"""


def _variant_decoders():
    import cv2

    from actor.browser import unpack_frame
    from actor.preprocess import PLAY_REGION, preprocess

    def dense(h, w, origin):
        def f(s):
            bits = np.unpackbits(np.frombuffer(base64.b64decode(s), np.uint8)).reshape(h, w)
            return preprocess(bits * np.uint8(255), origin)
        return f

    def png(s):
        raw = np.frombuffer(base64.b64decode(s.split(",", 1)[1]), np.uint8)
        return preprocess(cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)[..., 3])

    x, y, w, h = PLAY_REGION
    return {
        "state_only": lambda s: None,
        "full_canvas_dense_bits": dense(150, 600, (0, 0)),
        "play_area_dense_bits": dense(h, w, (x, y)),
        "play_area_sparse_bits": lambda s: preprocess(unpack_frame(s, h, w), (x, y)),
        "play_area_alpha_bytes": lambda s: preprocess(
            np.frombuffer(base64.b64decode(s), np.uint8).reshape(h, w), (x, y)),
        "full_canvas_png": png,
    }


def variants(rounds: int, seconds: float, k: int = 4) -> dict:
    """obs/s of each variant of what the page returns, and with the canvas on the page."""
    from actor.browser import DinoBrowser
    from actor.preprocess import PLAY_REGION

    decoders = _variant_decoders()
    out: dict[str, list[float]] = {}
    browser = DinoBrowser(region=PLAY_REGION)
    try:
        browser._eval(_VARIANT_JS)
        for attached in (False, True):
            if attached:  # as the game has it: on the page, composited every frame
                browser._eval("(Runner.getInstance().containerEl.appendChild("
                              "Runner.getInstance().canvas), true)")
            names = list(decoders) if not attached else ["play_area_sparse_bits",
                                                         "full_canvas_dense_bits"]
            for _ in range(rounds):
                for name in names:
                    decode = decoders[name]
                    expression = (f"[__dino.step(%d, {k}, false), __variant.{name}()]")
                    browser.reset(1)
                    n, start = 0, time.perf_counter()
                    while n % 16 or time.perf_counter() - start < seconds:
                        state, frame = browser._eval(expression % (1 if n % 15 == 0 else 0))
                        decode(frame)
                        n += 1
                        if state[0]:
                            browser.reset(1)
                    label = name + ("_canvas_on_page" if attached else "")
                    out.setdefault(label, []).append(n / (time.perf_counter() - start))
    finally:
        browser.close()
    return {name: {"median": median(v), "rounds": [round(x, 1) for x in v]} for name, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dino bench env", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ks", default="1,4", help="frames per step to measure (default 1,4)")
    parser.add_argument("--transports", default=",".join(TRANSPORTS),
                        help="websocket and/or selenium (default both)")
    parser.add_argument("--rounds", type=int, default=3, help="runs per figure (default 3)")
    parser.add_argument("--seconds", type=float, default=4.0, help="seconds per run (default 4)")
    parser.add_argument("--no-parallel", action="store_true", help="skip the two-browser runs")
    parser.add_argument("--no-actor-loop", action="store_true", help="skip the actor loop")
    parser.add_argument("--variants", action="store_true",
                        help="also compare what the page could return per step")
    a = parser.parse_args(argv)
    ks = [int(k) for k in a.ks.split(",")]
    transports = [t for t in a.transports.split(",") if t]
    if any(t not in TRANSPORTS for t in transports) or any(k < 1 for k in ks) or a.rounds < 1:
        parser.error(f"--transports takes {', '.join(TRANSPORTS)}; --ks and --rounds are >= 1")
    figures: dict = {"bench": "env", "seconds": a.seconds, "rounds": a.rounds, "obs_per_s": {}}
    for transport in transports:
        one = obs_per_s(transport, ks, a.rounds, a.seconds, 1)
        figures["obs_per_s"][transport] = {k: {"one_browser": v} for k, v in one.items()}
        for k, v in one.items():
            print(f"{transport} {k}: one browser {v['median']} obs/s {v['rounds']}", flush=True)
        if not a.no_parallel:
            two = obs_per_s(transport, ks, a.rounds, a.seconds, 2)
            for k, v in two.items():
                figures["obs_per_s"][transport][k]["two_browsers"] = v
                print(f"{transport} {k}: two browsers {v['median']} obs/s {v['rounds']}", flush=True)
    if not a.no_actor_loop:
        loop = actor_loop_steps_per_s(a.rounds, a.seconds)
        figures["actor_loop_steps_per_s"] = loop
        print(f"actor loop: {loop['median']} steps/s {loop['rounds']}; with a torch forward "
              f"{loop['torch_forward']['median']} {loop['torch_forward']['rounds']}", flush=True)
    if a.variants:
        figures["variants_obs_per_s"] = v = variants(a.rounds, a.seconds)
        for name, fig in v.items():
            print(f"variant {name}: {fig['median']} obs/s {fig['rounds']}", flush=True)
    emit(figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
