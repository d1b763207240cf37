"""Shared fixtures: the recorded peer traces and the ROM (tests need the real ROM)."""
import json
from pathlib import Path

import pytest

from warpzone import roms

PEER = Path(__file__).resolve().parents[2] / "tests" / "data" / "peer"


def peer_trace(name):
    """(actions, rows) of a trace recorded from gym-super-mario-bros 7.4.0."""
    actions = [int(x) for x in (PEER / f"{name}.actions").read_text().split()]
    rows = [json.loads(line) for line in (PEER / f"{name}.jsonl").read_text().splitlines()]
    return actions, rows


def peer_frames(name):
    """The CRC-32 of each step's peer observation without line 0 (record_frames.py)."""
    return [int(x, 16) for x in (PEER / f"{name}.frames").read_text().split()]


@pytest.fixture(scope="session")
def rom():
    return roms.find_rom()


@pytest.fixture(scope="session")
def lost_levels_rom():
    try:
        return roms.find_rom(lost_levels=True)
    except FileNotFoundError:
        return roms.fetch(["super-mario-bros-lost-levels.nes"], quiet=True)[
            "super-mario-bros-lost-levels.nes"]
