"""warpzone: Super Mario Bros for Gymnasium on warpzone's exact, fast NES emulator.

    import gymnasium as gym
    import warpzone
    env = gym.make("warpzone/SuperMarioBros-1-1-v0", actions="simple")

Ids follow gym-super-mario-bros (`SuperMarioBros-v0..v3`, `SuperMarioBros-W-S-v0..v3`,
`SuperMarioBrosRandomStages-v0..v3`, `SuperMarioBros2-v0/v1`, `SuperMarioBros2-W-S-v0/v1`)
under the `warpzone/` namespace. `warpzone.make_vec` builds a vectorised env stepped in
Rust threads.
"""
import warnings

# The -v0..-v3 suffixes are ROM modes (vanilla, downsample, pixel, rectangle), not
# versions: Gymnasium's "out of date" warning for v0 is wrong here.
warnings.filterwarnings("ignore", message=r".*warpzone/.* is out of date")

from . import actions, roms  # noqa: E402
from ._registration import ids, register_all  # noqa: E402
from .actions import COMPLEX_MOVEMENT, RIGHT_ONLY, SIMPLE_MOVEMENT  # noqa: E402
from .env import SuperMarioBrosEnv  # noqa: E402
from .vector import WarpzoneVectorEnv, make_vec  # noqa: E402

register_all()

__all__ = [
    "COMPLEX_MOVEMENT",
    "RIGHT_ONLY",
    "SIMPLE_MOVEMENT",
    "SuperMarioBrosEnv",
    "WarpzoneVectorEnv",
    "actions",
    "ids",
    "make_vec",
    "roms",
]
