#!/usr/bin/env python3
"""Records the peer's frames for a recorded trace: replays ACTIONS (one action index per
line, as scripts/peer/record_trace.py writes them) through gym-super-mario-bros 7.4.0 on
nes-py 8.2.1 and writes FRAMES: for each step, the CRC-32 of its 240x256x3 RGB observation
without line 0, as 8 hex digits a line. tests/env_parity.rs and python/tests/test_parity.py
compare warpzone's frames with these, byte for byte.

Line 0 is left out because the peer draws on it the sprites it selected on line 239 (for
line 240) and reads their pattern rows with a negative row offset, where the NES shows no
sprites on line 0 (sprite evaluation does not run on the pre-render line) and warpzone
shows none either; in the recorded traces that touches 140 of 20,000 frames, a few
pixels of the top line each.

Set-up: the peer venv of scripts/peer/record_trace.py.
Usage:
    .peer-venv/bin/python scripts/peer/record_frames.py --stage 1-1 --action-set simple \\
        --actions tests/data/peer/1-1.actions --frames tests/data/peer/1-1.frames

As in record_trace.py, the env is used without wrappers and a finished episode is reset
before the next action; the observation of that reset is not recorded.
"""
import argparse
import sys
import zlib

from gym_super_mario_bros import SuperMarioBrosEnv

from record_trace import BUTTONS, SETS  # the same button table and action sets


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--stage", default="1-1", help="W-S, or 'full' for the full game")
    p.add_argument("--action-set", default="simple", choices=sorted(SETS))
    p.add_argument("--actions", required=True)
    p.add_argument("--frames", required=True)
    a = p.parse_args()

    target = None if a.stage == "full" else tuple(int(x) for x in a.stage.split("-"))
    env = SuperMarioBrosEnv(target=target)
    pads = [sum(BUTTONS[b] for b in c) for c in SETS[a.action_set]]
    actions = [int(x) for x in open(a.actions).read().split()]
    env.reset()
    with open(a.frames, "w") as out:
        for action in actions:
            obs, _, done, _ = env.step(pads[action])
            out.write(f"{zlib.crc32(obs[1:].tobytes()):08x}\n")
            if done:
                env.reset()
    return 0


if __name__ == "__main__":
    sys.exit(main())
