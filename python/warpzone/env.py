"""`SuperMarioBrosEnv`: a Gymnasium env with gym-super-mario-bros semantics on warpzone's
emulator. Without wrapper options one `step` is one NES step on 240x256x3 RGB frames, as
in the peer; `frame_skip`, `gray`, `resize`, `stack`, `max_pool` or `observation="tiles"`
turn on warpzone's pipeline, done in Rust."""
import json

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native, actions as _actions, roms

# The env crate's observation kinds (env/src/config.rs `ObsKind`).
OBSERVATIONS = ("pixels", "tiles", "tiles-state", "mario-box")
REWARDS = ("peer-v9", "peer-v7")
_WORLD_LETTERS = {"A": 10, "B": 11, "C": 12, "D": 13}


def parse_stage(s, lost_levels=False):
    """(world, stage) from 'W-S', a (world, stage) pair; Lost Levels worlds A-D are 10-13."""
    if isinstance(s, str):
        try:
            w, st = s.strip().split("-")
            w = _WORLD_LETTERS[w.upper()] if lost_levels and w.upper() in _WORLD_LETTERS else int(w)
            pair = (w, int(st))
        except (ValueError, KeyError):
            raise ValueError(f"stage {s!r} is not W-S, e.g. '1-1'") from None
    else:
        try:
            w, st = s
            pair = (int(w), int(st))
        except (TypeError, ValueError):
            raise ValueError(f"stage {s!r} is not a (world, stage) pair or 'W-S'") from None
    worlds = 13 if lost_levels else 8
    if not (1 <= pair[0] <= worlds and 1 <= pair[1] <= 4):
        raise ValueError(f"stage {s!r} does not exist: worlds are 1..{worlds}, stages 1..4")
    return pair


def _statics(task_id, lost_levels, rom_mode, target):
    game = "lost_levels" if lost_levels else "smb1"
    return {
        "game": game,
        "game_family": game,
        "rom_mode": rom_mode,
        "single_stage": target is not None,
        "task_id": task_id,
        "target_stage": None if target is None else target[1],
        "target_world": None if target is None else target[0],
        "timeout": False,
    }


def _resize(resize):
    if resize is None:
        return None
    if isinstance(resize, int):
        return (resize, resize)
    try:
        h, w = resize
        return (int(h), int(w))
    except (TypeError, ValueError):
        raise ValueError(f"resize={resize!r}: pass an int or a (height, width) pair") from None


def pipeline_options(combos, reward, frame_skip, max_pool, gray, resize, stack, observation,
                     one_life, max_episode_steps):
    """The env crate's config keys for the wrapper options (see env/src/config.rs)."""
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation={observation!r}: use 'pixels', 'tiles', 'tiles-state' or 'mario-box'")
    k = 1 if frame_skip is None else frame_skip
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"frame_skip={frame_skip!r} must be an int of at least 1")
    h, w = _resize(resize) or (240, 256)
    if combos is None:
        combos = [_actions.pad_combo(b) for b in range(256)]
    return {
        "actions": combos,
        "frame_skip": k,
        "max_pool": bool(k > 1 if max_pool is None else max_pool),
        "observation": observation,
        "grayscale": True if observation != "pixels" else bool(gray),
        "width": w,
        "height": h,
        "stack": 1 if stack is None else int(stack),
        "one_life": bool(one_life),
        "max_episode_steps": int(max_episode_steps or 0),
        "reward": "peer-v9" if reward == "peer-v9" else "peer",
    }


class SuperMarioBrosEnv(gym.Env):
    """Super Mario Bros (or the Lost Levels) for Gymnasium.

    Arguments: `target` (a stage 'W-S' or (world, stage); None plays the full game),
    `stages` (a list of stages, one drawn per episode), `lost_levels`, `rom_mode`
    ('vanilla', 'downsample', 'pixel', 'rectangle'), `actions` ('simple', 'right-only',
    'complex', 'right-jump' or a list of button combinations; None: the pad byte 0..255),
    `reward` ('peer-v9' default, 'peer-v7'), wrapper options `frame_skip`, `max_pool`,
    `gray`, `resize`, `stack`, `observation` ('pixels', 'tiles', 'tiles-state' or 'mario-box'), `one_life`,
    `render_mode` ('rgb_array'), `rom` (a ROM path instead of the fetched one).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, target=None, stages=None, lost_levels=False, rom_mode="vanilla",
                 actions=None, reward="peer-v9", frame_skip=None, max_pool=None, gray=None,
                 resize=None, stack=None, observation="pixels", one_life=False,
                 max_episode_steps=None, render_mode=None, rom=None, task_id=None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is not supported: use 'rgb_array' or None")
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}: use 'peer-v9' (9.1's default) or 'peer-v7' (7.4's)")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation={observation!r}: use 'pixels', 'tiles', 'tiles-state' or 'mario-box'")
        if target is not None and stages is not None:
            raise ValueError("pass target (one stage) or stages (one drawn per episode), not both")
        self.render_mode = render_mode
        self.lost_levels = bool(lost_levels)
        target = None if target is None else parse_stage(target, self.lost_levels)
        pairs = [parse_stage(s, self.lost_levels) for s in stages] if stages is not None else None
        if pairs is not None and not pairs:
            raise ValueError("stages is empty: pass at least one stage such as '1-1'")
        rom = rom if rom is not None else roms.find_rom(self.lost_levels, rom_mode)
        combos = _actions.resolve(actions)
        self.action_combos = combos
        statics = _statics(task_id, self.lost_levels, rom_mode, target)
        game = "lost-levels" if self.lost_levels else "smb1"
        stage_list = [target] if target is not None else pairs
        self.pipelined = (observation != "pixels" or any(
            v is not None for v in (frame_skip, max_pool, gray, resize, stack))
            or one_life or max_episode_steps)
        if self.pipelined:
            opts = pipeline_options(combos, reward, frame_skip, max_pool, gray, resize, stack,
                                    observation, one_life, max_episode_steps)
            self._native = _native.Pipeline(rom, json.dumps(opts), game, stage_list, statics)
            shape = tuple(self._native.shape)
            if stack is None:
                shape = shape[1:]
            self._shape = shape
        else:
            pads = None if combos is None else [_actions.pad_byte(c) for c in combos]
            self._native = _native.Game(rom, game, stage_list, pads, reward, statics)
            self._shape = None
            self.reward_range = (-15, 15)
            shape = (_native.SCREEN_HEIGHT, _native.SCREEN_WIDTH, 3)
        self.observation_space = spaces.Box(0, 255, shape, np.uint8)
        self.action_space = spaces.Discrete(self._native.action_count)
        self._random = stages is not None and not self.pipelined
        self._stage_count = len(pairs) if pairs is not None else 1

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if self.pipelined:
            obs, info = self._native.reset(seed)
            if self._shape is not None:
                obs = obs.reshape(self._shape)
            return obs, info
        index = int(self.np_random.integers(self._stage_count)) if self._random else 0
        return self._native.reset(index)

    def step(self, action):
        out = self._native.step(action)
        if self._shape is not None:
            obs, r, term, trunc, info = out
            return obs.reshape(self._shape), r, term, trunc, info
        return out

    def render(self):
        if self.render_mode == "rgb_array":
            return self._native.render()
        return None

    def save_state(self):
        """The game's whole state as bytes (`load_state` restores it)."""
        if self.pipelined:
            raise NotImplementedError(
                "save_state works on envs without wrapper options (frame_skip, gray, resize, "
                "stack, observation='tiles'): make the env without them")
        return self._native.save_state()

    def load_state(self, state):
        """Restores bytes from `save_state` of an env made the same way."""
        if self.pipelined:
            raise NotImplementedError(
                "load_state works on envs without wrapper options (frame_skip, gray, resize, "
                "stack, observation='tiles'): make the env without them")
        if not isinstance(state, (bytes, bytearray, memoryview)):
            raise ValueError(f"state must be bytes from save_state(), got {type(state).__name__}")
        self._native.load_state(bytes(state))

    @property
    def ram(self):
        """The 2 KiB work RAM (a copy)."""
        return self._native.ram()

    def close(self):
        self._native.close()
        super().close()
