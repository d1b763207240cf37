"""`make_vec`: N envs stepped in Rust threads as one Gymnasium `VectorEnv`.

The wrappers run in Rust; observations of all envs live in one buffer that the returned
arrays view (`copy=True`, the default, hands out a copy per step as Gymnasium's own
vector envs do; `copy=False` returns the live buffer, rewritten by the next step).
Episodes reset on the env's next step (Gymnasium's NEXT_STEP autoreset: that step's
action is ignored, its reward is 0 and `info["reset"]` marks it).
"""
import json

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from . import _native, actions as _actions, roms
from .env import REWARDS, parse_stage, pipeline_options

try:  # Gymnasium >= 1.1
    from gymnasium.vector import AutoresetMode
    _NEXT_STEP = AutoresetMode.NEXT_STEP
except ImportError:  # Gymnasium 1.0 knows only next-step autoreset
    _NEXT_STEP = "NextStep"

# Preset wrapper stacks; explicit keyword arguments override them.
WRAPPERS = {
    # DeepMind's Atari stack: skip 4 with max-pool, gray 84x84, stack 4, one life.
    "atari": dict(frame_skip=4, max_pool=True, gray=True, resize=84, stack=4, one_life=True),
    # The same on the tiles grid read from RAM.
    "tiles": dict(frame_skip=4, observation="tiles", stack=4, one_life=True),
    # One NES step a step, RGB full frames (3, 240, 256) per env.
    "none": dict(frame_skip=1, max_pool=False, gray=False, stack=1),
}


def _parse_id(env_id):
    """(lost_levels, rom_mode, stages) of a gym-super-mario-bros id."""
    name = env_id.split("/", 1)[-1]
    try:
        base, version = name.rsplit("-v", 1)
        rom_mode = ("vanilla", "downsample", "pixel", "rectangle")[int(version)]
    except (ValueError, IndexError):
        raise ValueError(f"unknown env id {env_id!r}: use e.g. 'SuperMarioBros-1-1-v0'") from None
    if base == "SuperMarioBros":
        return False, rom_mode, None
    if base == "SuperMarioBrosRandomStages":
        return False, rom_mode, [(w, s) for w in range(1, 9) for s in range(1, 5)]
    if base == "SuperMarioBros2":
        return True, rom_mode, None
    for prefix, lost in (("SuperMarioBros2-", True), ("SuperMarioBros-", False)):
        if base.startswith(prefix):
            return lost, rom_mode, [parse_stage(base[len(prefix):], lost)]
    raise ValueError(f"unknown env id {env_id!r}: use e.g. 'SuperMarioBros-1-1-v0'")


class WarpzoneVectorEnv(gym.vector.VectorEnv):
    """See `make_vec`."""

    metadata = {"autoreset_mode": _NEXT_STEP, "render_modes": []}

    def __init__(self, env_id="SuperMarioBros-1-1-v0", num_envs=1, num_threads=1,
                 wrappers="atari", actions="simple", reward="peer-v9", stages=None,
                 copy=True, rom=None, seed=0, **options):
        if wrappers is not None and wrappers not in WRAPPERS:
            raise ValueError(f"unknown wrappers {wrappers!r}: use one of {sorted(WRAPPERS)} or None")
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}: use 'peer-v9' or 'peer-v7'")
        allowed = {"frame_skip", "max_pool", "gray", "resize", "stack", "observation",
                   "one_life", "max_episode_steps"}
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise TypeError(f"make_vec got unknown options {unknown}: use {sorted(allowed)}")
        lost, rom_mode, id_stages = _parse_id(env_id)
        if stages is not None:
            id_stages = [parse_stage(s, lost) for s in stages]
        opts = dict(WRAPPERS.get(wrappers or "none"))
        opts.update(options)
        opts.setdefault("observation", "pixels")
        for k in ("frame_skip", "max_pool", "gray", "resize", "stack", "one_life",
                  "max_episode_steps"):
            opts.setdefault(k, None)
        cfg = pipeline_options(_actions.resolve(actions), reward, **opts)
        rom = rom if rom is not None else roms.find_rom(lost, rom_mode)
        game = "lost-levels" if lost else "smb1"
        self._native = _native.Vector(rom, json.dumps(cfg), game, id_stages, int(num_envs),
                                      int(num_threads), int(seed))
        self.num_envs = int(num_envs)
        self._copy = copy
        shape = tuple(self._native.shape)
        self._obs = self._native.buffer().reshape((self.num_envs,) + shape)
        self._obs.flags.writeable = False
        self.single_observation_space = spaces.Box(0, 255, shape, np.uint8)
        self.single_action_space = spaces.Discrete(self._native.action_count)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    @property
    def num_threads(self):
        return self._native.threads

    def _out(self):
        return self._obs.copy() if self._copy else self._obs

    def reset(self, *, seed=None, options=None):
        if isinstance(seed, (list, tuple)):
            seed = seed[0]
        if seed is not None:
            self._np_random, _ = gym.utils.seeding.np_random(seed)
        self._native.reset(None if seed is None else int(seed))
        return self._out(), {}

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        rewards, term, trunc, info = self._native.step(actions)
        return self._out(), rewards, term, trunc, info

    def close_extras(self, **kwargs):
        self._native.close()


def make_vec(env_id="SuperMarioBros-1-1-v0", num_envs=1, num_threads=1, wrappers="atari",
             **kwargs):
    """A `gymnasium.vector.VectorEnv` of `num_envs` envs of `env_id` (a gym-super-mario-bros
    id, with or without `warpzone/`), stepped by `num_threads` threads with the GIL
    released. `wrappers`: 'atari' (default), 'tiles', 'none' or None; keyword options
    `actions`, `reward`, `stages`, `frame_skip`, `max_pool`, `gray`, `resize`, `stack`,
    `observation`, `one_life`, `max_episode_steps`, `copy`, `rom`, `seed` as for the
    single env."""
    return WarpzoneVectorEnv(env_id, num_envs=num_envs, num_threads=num_threads,
                             wrappers=wrappers, **kwargs)
