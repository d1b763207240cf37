"""Registers the gym-super-mario-bros ids under `warpzone/` with Gymnasium."""
import gymnasium as gym

_ENTRY = "warpzone.env:SuperMarioBrosEnv"
_MODES = ("vanilla", "downsample", "pixel", "rectangle")
_LOST_LEVELS_MODES = ("vanilla", "downsample")
_REGISTERED = []


def _world_label(world):
    return str(world) if world <= 9 else chr(ord("A") + world - 10)


def _register(name, **kwargs):
    env_id = "warpzone/" + name
    kwargs.setdefault("task_id", name)
    gym.register(id=env_id, entry_point=_ENTRY, kwargs=kwargs, nondeterministic=False)
    _REGISTERED.append(env_id)


def register_all():
    """Registers every id once."""
    if _REGISTERED:
        return
    for v, mode in enumerate(_MODES):
        _register(f"SuperMarioBros-v{v}", rom_mode=mode)
        _register(f"SuperMarioBrosRandomStages-v{v}", rom_mode=mode,
                  stages=[f"{w}-{s}" for w in range(1, 9) for s in range(1, 5)])
        for w in range(1, 9):
            for s in range(1, 5):
                _register(f"SuperMarioBros-{w}-{s}-v{v}", rom_mode=mode, target=(w, s))
                # 9.1's alias spelling without the dash after the game name.
                _register(f"SuperMarioBros{w}-{s}-v{v}", rom_mode=mode, target=(w, s),
                          task_id=f"SuperMarioBros-{w}-{s}-v{v}")
    for v, mode in enumerate(_LOST_LEVELS_MODES):
        _register(f"SuperMarioBros2-v{v}", rom_mode=mode, lost_levels=True)
        for w in range(1, 14):
            for s in range(1, 5):
                _register(f"SuperMarioBros2-{_world_label(w)}-{s}-v{v}", rom_mode=mode,
                          lost_levels=True, target=(w, s))


def ids():
    """Every registered id."""
    return list(_REGISTERED)
