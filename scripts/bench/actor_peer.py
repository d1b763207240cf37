#!/usr/bin/env python3
"""Side-by-side actor benchmark: the seeds' actor loop (nes-py / gym-super-mario-bros plus a
PyTorch CPU forward of the same network, batch 1 per step) against `warpzone bench actor`,
one core each (taskset -c 0).

Peer loop per agent step: epsilon-greedy with one forward of the Nature CNN on the
4x84x84 stack (batch 1, torch.no_grad, 1 intra-op thread), frame skip 4 with max-pool of
the last two frames, grayscale, resize 84x84 (cv2.INTER_AREA), SIMPLE_MOVEMENT; the
transition (obs, action, reward, next obs, done) is appended to a Python deque as the
seeds' replay buffers do. No network streaming: that only flatters the peer.

Set-up: the peer venv (.peer-venv, numpy<2, opencv-python-headless) and torch==2.11.0 from
the project venv (.venv), found through sys.path so the peer's numpy wins.
Usage:  .peer-venv/bin/python scripts/bench/actor_peer.py [--seconds 10]
            [--warpzone "target/release/warpzone bench actor --json"]
"""
import argparse
import glob
import json
import os
import random
import shlex
import subprocess
import sys
import time
from collections import deque

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
# torch lives in the project venv; append (not prepend) so the peer's numpy<2 is used.
for sp in glob.glob(os.path.join(ROOT, ".venv", "lib", "python3*", "site-packages")):
    sys.path.append(sp)

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from gym_super_mario_bros import SuperMarioBrosEnv  # noqa: E402
from gym_super_mario_bros.actions import SIMPLE_MOVEMENT  # noqa: E402

BUTTONS = {"right": 0x80, "left": 0x40, "down": 0x20, "up": 0x10, "start": 0x08,
           "select": 0x04, "B": 0x02, "A": 0x01, "NOOP": 0x00}
PADS = [sum(BUTTONS[b] for b in c) for c in SIMPLE_MOVEMENT]


def nature(n_actions):
    return torch.nn.Sequential(
        torch.nn.Conv2d(4, 32, 8, 4), torch.nn.ReLU(),
        torch.nn.Conv2d(32, 64, 4, 2), torch.nn.ReLU(),
        torch.nn.Conv2d(64, 64, 3, 1), torch.nn.ReLU(),
        torch.nn.Flatten(), torch.nn.Linear(3136, 512), torch.nn.ReLU(),
        torch.nn.Linear(512, n_actions))


def peer(seconds, warmup):
    torch.set_num_threads(1)
    net = nature(len(PADS)).eval()
    env = SuperMarioBrosEnv(target=(1, 1))
    rng = random.Random(0)
    obs = env.reset()
    stack = deque(maxlen=4)
    replay = deque(maxlen=10000)

    def proc(frame):
        g = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
        return cv2.resize(g, (84, 84), interpolation=cv2.INTER_AREA)

    for _ in range(4):
        stack.append(proc(obs))
    state = np.stack(stack)
    buf = np.zeros((2,) + obs.shape, dtype=np.uint8)
    steps, t0, start = 0, None, time.perf_counter()
    while True:
        now = time.perf_counter()
        if t0 is None and now - start >= warmup:
            t0, steps = now, 0
        if t0 is not None and now - t0 >= seconds:
            break
        with torch.no_grad():
            q = net(torch.from_numpy(state).unsqueeze(0).float() / 255.0)
        a = rng.randrange(len(PADS)) if rng.random() < 0.1 else int(q.argmax(1).item())
        done, total = False, 0.0
        for i in range(4):
            obs, r, done, _ = env.step(PADS[a])
            total += r
            if i == 2:
                buf[0] = obs
            if i == 3:
                buf[1] = obs
            if done:
                break
        stack.append(proc(buf.max(axis=0)))
        nxt = np.stack(stack)
        replay.append((state, a, total, nxt, done))
        state = nxt
        steps += 1
        if done:
            obs = env.reset()
            for _ in range(4):
                stack.append(proc(obs))
            state = np.stack(stack)
    return steps / (time.perf_counter() - t0)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--warmup", type=float, default=2.0)
    p.add_argument("--warpzone", default="target/release/warpzone bench actor --json",
                   help="command printing the actor bench JSON as its last line")
    a = p.parse_args()
    os.sched_setaffinity(0, {0})
    peer_rate = peer(a.seconds, a.warmup)
    out = subprocess.run(["taskset", "-c", "0"] + shlex.split(a.warpzone),
                         check=True, capture_output=True, text=True).stdout
    ours = json.loads(out.strip().splitlines()[-1])
    rates = {r["model"]: r["agent_steps_per_s"] for r in ours.get("results", [])}
    report = {
        "peer_agent_steps_per_s": round(peer_rate, 1),
        "warpzone_agent_steps_per_s": ours["agent_steps_per_s"],
        "warpzone_by_model": rates,
        "ratio": round(ours["agent_steps_per_s"] / peer_rate, 2),
    }
    print(f"peer     nature cnn, batch 1: {peer_rate:8.1f} agent steps/s/core")
    for m, r in rates.items():
        print(f"warpzone {m:>10}:           {r:8.1f} agent steps/s/core")
    print(f"ratio (nature cnn):           {report['ratio']:8.2f}x")
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
