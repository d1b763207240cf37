#!/usr/bin/env python3
"""Side-by-side environment benchmark: nes-py / gym-super-mario-bros (the peer) against
`warpzone env bench`, in one run on the same machine, one core each (taskset -c 0).

Measures, for the peer:
  raw        NES frames/s with random pad bytes (NESEnv.step; nes-py always draws)
  pipeline   agent steps/s of: skip 4 with max-pool of the last 2 frames, grayscale,
             resize 84x84 (cv2.INTER_AREA), stack 4, SIMPLE_MOVEMENT, random actions
and reads warpzone's figures from the last JSON line of `warpzone env bench --json`.

Set-up: the peer venv of scripts/peer/record_trace.py, plus opencv-python-headless<4.11.
Usage:  .peer-venv/bin/python scripts/bench/env_peer.py [--seconds 10] [--warpzone target/release/warpzone]
"""
import argparse
import json
import os
import random
import subprocess
import sys
import time
from collections import deque

import cv2
import numpy as np
from gym_super_mario_bros import SuperMarioBrosEnv
from gym_super_mario_bros.actions import SIMPLE_MOVEMENT

BUTTONS = {"right": 0x80, "left": 0x40, "down": 0x20, "up": 0x10, "start": 0x08,
           "select": 0x04, "B": 0x02, "A": 0x01, "NOOP": 0x00}
PADS = [sum(BUTTONS[b] for b in c) for c in SIMPLE_MOVEMENT]


def raw(seconds):
    env = SuperMarioBrosEnv(target=(1, 1))
    env.reset()
    rng = random.Random(0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            # The NES core without the env's reward/info work: what "raw" means for the peer.
            env._frame_advance(rng.randrange(256))
        n += 100
    return n / (time.perf_counter() - t0)


def pipeline(seconds):
    env = SuperMarioBrosEnv(target=(1, 1))
    rng = random.Random(0)
    obs = env.reset()
    stack = deque(maxlen=4)

    def proc(frame):
        g = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
        return cv2.resize(g, (84, 84), interpolation=cv2.INTER_AREA)

    for _ in range(4):
        stack.append(proc(obs))
    steps, frames, t0 = 0, 0, time.perf_counter()
    buf = np.zeros((2,) + obs.shape, dtype=np.uint8)
    while time.perf_counter() - t0 < seconds:
        pad = PADS[rng.randrange(len(PADS))]
        done = False
        for i in range(4):
            obs, _, done, _ = env.step(pad)
            frames += 1
            if i == 2:
                buf[0] = obs
            if i == 3:
                buf[1] = obs
            if done:
                break
        stack.append(proc(buf.max(axis=0)))
        _ = np.stack(stack)
        steps += 1
        if done:
            obs = env.reset()
    dt = time.perf_counter() - t0
    return steps / dt, frames / dt


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--warpzone", default="target/release/warpzone")
    a = p.parse_args()
    os.sched_setaffinity(0, {0})
    peer_raw = raw(a.seconds)
    peer_steps, peer_frames = pipeline(a.seconds)
    out = subprocess.run(["taskset", "-c", "0", a.warpzone, "env", "bench", "--json",
                          "--seconds", str(a.seconds), "--cores", "1"],
                         check=True, capture_output=True, text=True).stdout
    ours = json.loads(out.strip().splitlines()[-1])
    report = {
        "peer_frames_per_s": round(peer_raw, 1),
        "peer_agent_steps_per_s": round(peer_steps, 1),
        "peer_pipeline_frames_per_s": round(peer_frames, 1),
        "warpzone_frames_per_s": ours["frames_per_s"],
        "warpzone_agent_steps_per_s": ours["agent_steps_per_s"],
        "raw_ratio": round(ours["frames_per_s"] / peer_raw, 2),
        "pipeline_ratio": round(ours["agent_steps_per_s"] / peer_steps, 2),
    }
    print(f"peer     raw {peer_raw:9.1f} frames/s   pipeline {peer_steps:8.1f} agent steps/s")
    print(f"warpzone raw {ours['frames_per_s']:9.1f} frames/s   pipeline {ours['agent_steps_per_s']:8.1f} agent steps/s")
    print(f"ratio    raw {report['raw_ratio']:9.2f}x          pipeline {report['pipeline_ratio']:8.2f}x")
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
