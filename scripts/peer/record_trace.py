#!/usr/bin/env python3
"""Records a parity trace from the peer: gym-super-mario-bros 7.4.0 on nes-py 8.2.1.

Writes two files: ACTIONS (one action index per line) and TRACE (one JSON object per step
with the keys `warpzone env trace` prints). The test tests/env_trace.rs replays ACTIONS
through `warpzone env trace` and compares every field.

Set-up of the peer (its own virtual environment; nes-py builds a C++ extension):
    python3 -m venv .peer-venv
    .peer-venv/bin/pip install "numpy<2" nes-py==8.2.1 gym-super-mario-bros==7.4.0 gym==0.26.2
Usage:
    .peer-venv/bin/python scripts/peer/record_trace.py --stage 1-1 --steps 3000 \
        --seed 1 --actions tests/data/peer/1-1.actions --trace tests/data/peer/1-1.jsonl

The env is used without gym.make and without JoypadSpace (gym 0.26's wrappers expect a
5-tuple step that nes-py does not return); action indices map to pad bytes with the same
button table JoypadSpace uses.
"""
import argparse
import json
import random
import sys

from gym_super_mario_bros import SuperMarioBrosEnv
from gym_super_mario_bros.actions import COMPLEX_MOVEMENT, RIGHT_ONLY, SIMPLE_MOVEMENT

BUTTONS = {"right": 0x80, "left": 0x40, "down": 0x20, "up": 0x10, "start": 0x08,
           "select": 0x04, "B": 0x02, "A": 0x01, "NOOP": 0x00}
SETS = {"right-only": RIGHT_ONLY, "simple": SIMPLE_MOVEMENT, "complex": COMPLEX_MOVEMENT}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--stage", default="1-1", help="W-S, or 'full' for the full game")
    p.add_argument("--action-set", default="simple", choices=sorted(SETS))
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--right-bias", type=float, default=0.6,
                   help="probability of a rightward action, so episodes get somewhere")
    p.add_argument("--actions", required=True)
    p.add_argument("--trace", required=True)
    a = p.parse_args()

    target = None if a.stage == "full" else tuple(int(x) for x in a.stage.split("-"))
    env = SuperMarioBrosEnv(target=target)
    combos = SETS[a.action_set]
    pads = [sum(BUTTONS[b] for b in c) for c in combos]
    right = [i for i, c in enumerate(combos) if "right" in c]
    rng = random.Random(a.seed)
    env.reset()
    # Hold each action a few steps, as agents with frame skip do.
    held, left = 0, 0
    with open(a.actions, "w") as fa, open(a.trace, "w") as ft:
        for step in range(a.steps):
            if left == 0:
                held = rng.choice(right) if rng.random() < a.right_bias else rng.randrange(len(pads))
                left = rng.randint(1, 12)
            left -= 1
            _, reward, done, info = env.step(pads[held])
            fa.write(f"{held}\n")
            row = {"step": step, "action": held, "reward": float(reward), "done": bool(done)}
            for k in ("coins", "flag_get", "life", "score", "stage", "status", "time", "world",
                      "x_pos", "y_pos"):
                v = info[k]
                row[k] = v if isinstance(v, str) else (bool(v) if k == "flag_get" else int(v))
            ft.write(json.dumps(row, sort_keys=True) + "\n")
            if done:
                env.reset()
    return 0


if __name__ == "__main__":
    sys.exit(main())
