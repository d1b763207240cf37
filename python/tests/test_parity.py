"""The traces recorded from gym-super-mario-bros 7.4.0 replay through the Python API field
for field (reward="peer-v7": the traces carry 7.4's reward), and every observation equals the
peer's byte for byte below line 0 (scripts/peer/record_frames.py says why not line 0)."""
import zlib

import pytest

import warpzone
from warpzone import actions as A

from conftest import peer_frames, peer_trace

FIELDS = ["reward", "done", "coins", "flag_get", "life", "score", "stage", "status", "time",
          "world", "x_pos", "y_pos"]


@pytest.mark.parametrize("name, target, action_set", [
    ("1-1", "1-1", A.SIMPLE_MOVEMENT),
    ("1-1-right", "1-1", A.RIGHT_ONLY),
    ("1-2", "1-2", A.SIMPLE_MOVEMENT),
    ("4-2-complex", "4-2", A.COMPLEX_MOVEMENT),
    ("8-4", "8-4", A.SIMPLE_MOVEMENT),
    ("full", None, A.SIMPLE_MOVEMENT),
])
def test_trace_replays(name, target, action_set):
    actions, rows = peer_trace(name)
    frames = peer_frames(name)
    env = warpzone.SuperMarioBrosEnv(target=target, actions=action_set, reward="peer-v7")
    env.reset(seed=0)
    for step, (a, want, frame) in enumerate(zip(actions, rows, frames)):
        obs, reward, term, trunc, info = env.step(a)
        got = dict(info, reward=reward, done=term or trunc)
        for k in FIELDS:
            assert got[k] == want[k], f"{name} step {step} field {k}: {got[k]!r} vs peer {want[k]!r}"
        crc = zlib.crc32(obs[1:].tobytes())
        assert crc == frame, f"{name} step {step}: frame {crc:08x} differs from the peer's {frame:08x}"
        if term or trunc:
            env.reset()
    assert len(rows) == len(actions) == len(frames)
