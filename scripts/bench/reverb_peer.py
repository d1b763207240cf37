#!/usr/bin/env python3
"""Reverb side of the replay benchmark: the peer figure `warpzone bench replay` is compared with.

Serves the items a naive DQN replay stores (obs and next obs as 4x84x84 uint8 stacks, action,
reward, discount) from a dm-reverb server with a prioritised table and a MinSize(1000) rate
limiter, with 2 inserter processes and one batch-256 TF-dataset sampler, all on this machine,
and prints the same JSON keys as the Rust bench:

    {"inserts_per_s": .., "samples_per_s": .., "bytes_per_transition": .., ...}

Counting: an insert is one item (one transition); a sample is one transition delivered, so a
batch of 256 counts 256. After each batch the learner sends new priorities for its keys, as
the Rust bench's learner does (`--no-priority-updates` leaves that out).

Install (own venv, git-ignored; Python 3.11, Linux x86_64 wheels from PyPI):

    python3 -m venv .peer-venv-reverb
    .peer-venv-reverb/bin/pip install "dm-reverb==0.14.0" "tensorflow-cpu==2.15.0" "numpy<2"

Run (the frames file holds the game frames the Rust bench's actors send, so both serve the
same items):

    target/release/warpzone bench replay --frames-out /tmp/frames.u8 --json
    .peer-venv-reverb/bin/python scripts/bench/reverb_peer.py --frames /tmp/frames.u8 [--seconds 10] [--inserters 2]
"""

import argparse
import json
import multiprocessing as mp
import os
import resource
import time

import numpy as np

H = W = 84
STACK = 4


def synthetic_frame(x: int, sprite_y: int) -> np.ndarray:
    """Mario-like frame: flat sky, clouds, bricks, pipes, blocks and a sprite (as the Rust bench)."""
    f = np.full((H, W), 146, np.uint8)
    ground = H - H // 7
    cols = (np.arange(W) + x)
    for r in range(ground, H):
        stagger = 0 if ((r - ground) // 4) % 2 == 0 else 4
        row = np.where(((r - ground) % 4 == 0) | (((cols + stagger) % 8) == 0), 40, 120)
        f[r] = row
    pipe = (cols % 96 >= 70) & (cols % 96 < 80)
    f[ground - 14:ground, pipe] = 90
    block = (cols % 64 >= 30) & (cols % 64 < 38)
    f[ground - 30:ground - 22, block] = 170
    cloud = (cols % 128 >= 10) & (cols % 128 < 30)
    f[8:14, cloud] = 235
    sy = min(sprite_y, ground - 8)
    f[sy:sy + 8, W // 3:W // 3 + 6] = 200
    return f


def frames(seed: int, n: int = 256):
    rng = np.random.default_rng(seed)
    x = int(rng.integers(0, 10000))
    out = []
    for i in range(n):
        x += 1 + int(rng.integers(0, 2))
        out.append(synthetic_frame(x, 40 + (i * 3) % 30))
    return out


def load_frames(path: str, seed: int, inserters: int, n: int = 256):
    """A stretch of n consecutive frames of the file `warpzone bench replay --frames-out`
    wrote (the same game frames its actors send), each inserter starting at its own place."""
    data = np.fromfile(path, dtype=np.uint8)
    if data.size == 0 or data.size % (H * W) != 0:
        raise SystemExit(f"{path}: expected raw {H}x{W} uint8 frames, got {data.size} bytes")
    pool = data.reshape(-1, H, W)
    base = (seed - 1) * len(pool) // max(inserters, 1)
    return [pool[(base + i) % len(pool)] for i in range(n)]


def inserter(address: str, seed: int, stop, count, frames_path, inserters):
    import reverb

    client = reverb.Client(address)
    fs = load_frames(frames_path, seed, inserters) if frames_path else frames(seed)
    rng = np.random.default_rng(seed)
    n = 0
    with client.trajectory_writer(num_keep_alive_refs=1) as w:
        i = 0
        while not stop.is_set():
            obs = np.stack(fs[i % 250:i % 250 + STACK])
            nxt = np.stack(fs[(i + 1) % 250:(i + 1) % 250 + STACK])
            w.append({
                "obs": obs,
                "next_obs": nxt,
                "action": np.int32(rng.integers(0, 7)),
                "reward": np.float32(rng.random()),
                "discount": np.float32(0.99),
            })
            w.create_item("replay", 1.0, {k: w.history[k][-1] for k in
                                          ("obs", "next_obs", "action", "reward", "discount")})
            i += 1
            n += 1
            if n % 64 == 0:
                w.flush()
                with count.get_lock():
                    count.value += 64
        w.flush()


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--inserters", type=int, default=2)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--capacity", type=int, default=200_000)
    ap.add_argument("--frames", help="raw 84x84 uint8 frames to insert, as written by "
                    "`warpzone bench replay --frames-out FILE` (default: synthetic frames)")
    ap.add_argument("--no-priority-updates", action="store_true",
                    help="sample only, without sending priorities back after each batch")
    args = ap.parse_args()
    if args.frames:
        load_frames(args.frames, 1, args.inserters)  # fail early on a bad file

    import reverb
    import tensorflow as tf

    sig = {
        "obs": tf.TensorSpec([STACK, H, W], tf.uint8),
        "next_obs": tf.TensorSpec([STACK, H, W], tf.uint8),
        "action": tf.TensorSpec([], tf.int32),
        "reward": tf.TensorSpec([], tf.float32),
        "discount": tf.TensorSpec([], tf.float32),
    }
    rss0 = rss_bytes()
    server = reverb.Server(tables=[reverb.Table(
        name="replay",
        sampler=reverb.selectors.Prioritized(0.6),
        remover=reverb.selectors.Fifo(),
        max_size=args.capacity,
        rate_limiter=reverb.rate_limiters.MinSize(1000),
        signature=sig,
    )])
    address = f"localhost:{server.port}"

    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    count = ctx.Value("q", 0)
    procs = [ctx.Process(target=inserter, args=(address, 1 + i, stop, count, args.frames, args.inserters)) for i in range(args.inserters)]
    for p in procs:
        p.start()

    ds = reverb.TrajectoryDataset.from_table_signature(
        server_address=address, table="replay", max_in_flight_samples_per_worker=2 * args.batch
    ).batch(args.batch).prefetch(4)
    it = iter(ds)
    next(it)  # warm-up: waits for MinSize
    learner = reverb.Client(address)
    prio_rng = np.random.default_rng(99)
    c0 = count.value
    t0 = time.perf_counter()
    sampled = 0
    while time.perf_counter() - t0 < args.seconds:
        b = next(it)
        sampled += int(b.data["action"].shape[0])
        if not args.no_priority_updates:
            # A prioritised learner sends new priorities for every batch, as the Rust
            # bench's learner does.
            keys = b.info.key.numpy()
            learner.mutate_priorities("replay", updates=dict(zip(
                (int(k) for k in keys), (0.1 + prio_rng.random(len(keys))).tolist())))
    dt = time.perf_counter() - t0
    c1 = count.value
    size = reverb.Client(address).server_info()["replay"].current_size
    rss1 = rss_bytes()
    stop.set()
    for p in procs:
        p.join(timeout=30)
    print(json.dumps({
        "inserts_per_s": (c1 - c0) / dt,
        "samples_per_s": sampled / dt,
        # Server process RSS growth per stored item (server, sampler and TF share a process).
        "bytes_per_transition": (rss1 - rss0) / max(size, 1),
        "duration_s": dt,
        "actors": args.inserters,
        "batch_size": args.batch,
        "size": size,
        "frames": args.frames or "synthetic (own generator)",
    }))


if __name__ == "__main__":
    main()
