"""The simulated world, pure JAX, with no knowledge of any agent."""

from aifdrive.world.params import MODE_NAMES, MODES, EnvParams, make_params, mode_id
from aifdrive.world.scenario import OBS_NAMES, OBS_SIZE, EnvState, observe, reset, step, ttc_s, visible

__all__ = ["MODES", "MODE_NAMES", "EnvParams", "EnvState", "OBS_NAMES", "OBS_SIZE", "make_params", "mode_id",
           "observe", "reset", "step", "ttc_s", "visible"]  # fmt: skip
