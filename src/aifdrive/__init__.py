"""aifdrive: an active-inference driver for occluded pedestrian crossings (HRI '26), in JAX."""

from aifdrive.world.gym_env import ENV_ID, register as _register

__version__ = "0.1.0"
_register()

__all__ = ["ENV_ID", "__version__"]
