#!/usr/bin/env python3
"""Side-by-side Python benchmark: the `warpzone` Gymnasium package against the peer,
gym-super-mario-bros 7.4.0 on nes-py 8.2.1, in one run on the same machine, each single-env
figure on one core (core 0).

Measures, each for --seconds, random SIMPLE_MOVEMENT actions on 1-1:
  single     env.step() steps/s, raw 240x256x3 frames (one NES step a step)
  wrapped    agent steps/s with skip 4 + max-pool, gray 84x84 (area), stack 4
  vector     agent steps/s of the wrapped env, N envs: warpzone.make_vec with 1 and 2
             threads; the peer under gymnasium.vector.AsyncVectorEnv with 2 workers

Set-up: the peer venv of scripts/peer/record_trace.py plus opencv-python-headless<4.11 and
gymnasium (for AsyncVectorEnv); warpzone installed into .venv (the README, "Python: a Gymnasium package").
Usage:  .venv/bin/python scripts/bench/gym_peer.py [--seconds 10] [--rounds 1] [--peer-python .peer-venv/bin/python]
The peer's half runs in a subprocess of the peer's interpreter (`--peer MODE`).
"""
import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import time
from collections import deque

SIMPLE = [["NOOP"], ["right"], ["right", "A"], ["right", "B"], ["right", "A", "B"], ["A"], ["left"]]
BUTTONS = {"right": 0x80, "left": 0x40, "down": 0x20, "up": 0x10, "start": 0x08,
           "select": 0x04, "B": 0x02, "A": 0x01, "NOOP": 0x00}
PADS = [sum(BUTTONS[b] for b in c) for c in SIMPLE]


def timed(seconds, body):
    """Calls body() (which returns the steps it made) until `seconds` pass; steps/s."""
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        n += body()
    return n / (time.perf_counter() - t0)


# --- the peer (runs in the peer venv) -------------------------------------------------

def peer_wrapped_env():
    """The peer with the usual wrappers, as a Gymnasium env (for AsyncVectorEnv too)."""
    import cv2
    import gymnasium
    import numpy as np
    from gym_super_mario_bros import SuperMarioBrosEnv

    class Wrapped(gymnasium.Env):
        def __init__(self):
            self.env = SuperMarioBrosEnv(target=(1, 1))
            self.observation_space = gymnasium.spaces.Box(0, 255, (4, 84, 84), np.uint8)
            self.action_space = gymnasium.spaces.Discrete(len(PADS))
            self.stack = deque(maxlen=4)
            self.buf = np.zeros((2, 240, 256, 3), np.uint8)

        def proc(self, frame):
            g = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
            return cv2.resize(g, (84, 84), interpolation=cv2.INTER_AREA)

        def reset(self, *, seed=None, options=None):
            obs = self.env.reset()
            for _ in range(4):
                self.stack.append(self.proc(obs))
            return np.stack(self.stack), {}

        def step(self, action):
            total, done, info = 0.0, False, {}
            for i in range(4):
                obs, r, done, info = self.env.step(PADS[int(action)])
                total += r
                # Max-pool the last two frames (nes-py hands out one buffer: copy).
                if i == 2:
                    self.buf[0] = obs
                if i == 3 or done:
                    self.buf[1] = obs
                if done:
                    break
            self.stack.append(self.proc(self.buf.max(axis=0)))
            return np.stack(self.stack), total, done, False, {}

    return Wrapped()


def peer(mode, seconds, num_envs):
    rng = random.Random(0)
    if mode == "single":
        from gym_super_mario_bros import SuperMarioBrosEnv
        env = SuperMarioBrosEnv(target=(1, 1))
        env.reset()

        def body():
            for _ in range(100):
                _, _, done, _ = env.step(PADS[rng.randrange(len(PADS))])
                if done:
                    env.reset()
            return 100
        return timed(seconds, body)
    if mode == "wrapped":
        env = peer_wrapped_env()
        env.reset()

        def body():
            for _ in range(25):
                if env.step(rng.randrange(len(PADS)))[2]:
                    env.reset()
            return 25
        return timed(seconds, body)
    if mode == "vector":
        import gymnasium
        import numpy as np
        venv = gymnasium.vector.AsyncVectorEnv([peer_wrapped_env] * num_envs)
        venv.reset(seed=0)
        gen = np.random.default_rng(0)

        def body():
            for _ in range(10):
                venv.step(gen.integers(len(PADS), size=num_envs))
            return 10 * num_envs
        rate = timed(seconds, body)
        venv.close()
        return rate
    raise SystemExit(f"unknown peer mode {mode}")


# --- warpzone (runs in .venv) -----------------------------------------------------------

def ours(mode, seconds, num_envs, threads):
    import gymnasium as gym
    import numpy as np
    import warpzone  # noqa: F401  (registers the ids)
    rng = random.Random(0)
    if mode in ("single", "wrapped"):
        kw = dict(frame_skip=4, gray=True, resize=84, stack=4) if mode == "wrapped" else {}
        env = gym.make("warpzone/SuperMarioBros-1-1-v0", actions="simple", **kw)
        env.reset(seed=0)
        per = 100 if mode == "single" else 25

        def body():
            for _ in range(per):
                _, _, term, trunc, _ = env.step(rng.randrange(7))
                if term or trunc:
                    env.reset()
            return per
        return timed(seconds, body)
    venv = warpzone.make_vec("SuperMarioBros-1-1-v0", num_envs=num_envs, num_threads=threads,
                             wrappers="atari")
    venv.reset(seed=0)
    gen = np.random.default_rng(0)

    def body():
        for _ in range(10):
            venv.step(gen.integers(7, size=num_envs))
        return 10 * num_envs
    return timed(seconds, body)


def run_peer(python, mode, seconds, num_envs):
    cmd = [python, os.path.abspath(__file__), "--peer", mode, "--seconds", str(seconds),
           "--num-envs", str(num_envs)]
    if mode != "vector":
        cmd = ["taskset", "-c", "0"] + cmd
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])["rate"]


def measure_round(a, all_cores):
    """Every figure once, the peer and warpzone back to back, with the round's ratios."""
    r = {}
    for mode in ("single", "wrapped"):
        r[f"peer_{mode}"] = run_peer(a.peer_python, mode, a.seconds, 2)
        os.sched_setaffinity(0, {min(all_cores)})
        r[f"warpzone_{mode}"] = ours(mode, a.seconds, 1, 1)
        os.sched_setaffinity(0, all_cores)
    r["peer_async_2_workers"] = run_peer(a.peer_python, "vector", a.seconds, 2)
    r["warpzone_vec_1_thread"] = ours("vector", a.seconds, a.num_envs, 1)
    r["warpzone_vec_2_threads"] = ours("vector", a.seconds, a.num_envs, 2)
    r = {name: round(v, 1) for name, v in r.items()}
    r["single_ratio"] = round(r["warpzone_single"] / r["peer_single"], 2)
    r["wrapped_ratio"] = round(r["warpzone_wrapped"] / r["peer_wrapped"], 2)
    r["vec_thread_scaling"] = round(r["warpzone_vec_2_threads"] / r["warpzone_vec_1_thread"], 2)
    r["vec_vs_peer_async"] = round(r["warpzone_vec_2_threads"] / r["peer_async_2_workers"], 2)
    return r


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--num-envs", type=int, default=8, help="envs of the vector runs")
    p.add_argument("--peer-python", default=".peer-venv/bin/python")
    p.add_argument("--rounds", type=int, default=1,
                   help="measure everything this many times, peer and warpzone back to back "
                        "each time, and report the medians")
    p.add_argument("--peer", default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.peer:
        print(json.dumps({"rate": peer(a.peer, a.seconds, min(a.num_envs, 2))}))
        return 0
    all_cores = os.sched_getaffinity(0)
    rounds = []
    for k in range(a.rounds):
        if a.rounds > 1:
            print(f"round {k + 1} of {a.rounds}", file=sys.stderr)
        rounds.append(measure_round(a, all_cores))
    # Each round measures the peer and warpzone back to back; on a shared VM whose speed
    # drifts by minutes, the median over rounds of the per-round ratios is the figure.
    r = {k: round(statistics.median(x[k] for x in rounds), 2) for k in rounds[0]}
    print(f"single env, raw frames   peer {r['peer_single']:8.1f}  warpzone {r['warpzone_single']:9.1f} steps/s  {r['single_ratio']:6.2f}x")
    print(f"single env, wrapped      peer {r['peer_wrapped']:8.1f}  warpzone {r['warpzone_wrapped']:9.1f} steps/s  {r['wrapped_ratio']:6.2f}x")
    print(f"vector ({a.num_envs} envs)          peer async x2 {r['peer_async_2_workers']:8.1f}  warpzone 1 thread {r['warpzone_vec_1_thread']:8.1f}  2 threads {r['warpzone_vec_2_threads']:8.1f} agent steps/s")
    print(f"                         2 vs 1 thread {r['vec_thread_scaling']:.2f}x   vs peer async {r['vec_vs_peer_async']:.2f}x")
    if a.rounds > 1:
        print(f"(medians over {a.rounds} rounds; each round's figures are under \"rounds\")")
        r["rounds"] = rounds
    print(json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
