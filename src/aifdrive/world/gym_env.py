"""Gymnasium face of the world: a thin wrapper that owns the PRNG key (gymnax's GymnaxToGymWrapper style).

Actions are normalised to [-1, 1]^2: -1..0 maps to full braking..0, 0..1 to 0..full throttle
(longitudinal); lateral maps symmetrically to +-ego_accel_lat_max. 0 means "no acceleration".
"""

from __future__ import annotations



import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from aifdrive.world import scenario
from aifdrive.world.params import EnvParams, make_params

ENV_ID = "aifdrive/OccludedCrossing-v0"


def denormalize_action(action, params: EnvParams):
    """[-1, 1]^2 -> (longitudinal, lateral) acceleration [m/s^2]. Works on NumPy and JAX arrays."""
    lon, lat = action[..., 0], action[..., 1]
    lon_mps2 = jnp.where(lon < 0, -lon * params.ego_accel_lon_min_mps2, lon * params.ego_accel_lon_max_mps2)
    return jnp.stack([lon_mps2, lat * params.ego_accel_lat_max_mps2], axis=-1)


def check_action(action, size: int = 2) -> np.ndarray:
    """A finite action of shape (size,), or a ValueError that says what is allowed."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action must be {size} numbers (longitudinal, lateral); got {action!r}") from None
    if a.shape != (size,):
        raise ValueError(f"action must have shape ({size},) (longitudinal, lateral); got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite (no NaN or inf); got {a.tolist()}")
    return a


class OccludedCrossingEnv(gym.Env):
    """``gymnasium.make("aifdrive/OccludedCrossing-v0", mode="random", render_mode=None, **world_params)``."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, mode: str = "random", render_mode: str | None = None, params: EnvParams | None = None, **overrides):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None; got {render_mode!r}")
        self.params = (params or make_params(mode)).replace(**overrides) if params else make_params(mode, **overrides)
        self.render_mode = render_mode
        # positions [m], velocities [m/s], accelerations [m/s^2], flags in [0, 1]
        high = np.array([1e3, 1e3, 100, 100, 100, 100, 1, 1e3, 1e3, 1], np.float32)
        low = np.where(np.isin(np.arange(scenario.OBS_SIZE), [6, 9]), 0.0, -high).astype(np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._reset = jax.jit(scenario.reset)
        self._step = jax.jit(scenario.step)
        self._info_fn = jax.jit(scenario.info)
        self._key = jax.random.PRNGKey(0)
        self._state = None
        self._window = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        elif self._state is None:
            self._key = jax.random.PRNGKey(int(self.np_random.integers(2**31)))
        self._key, k = jax.random.split(self._key)
        obs, self._state = self._reset(k, self.params)
        if self.render_mode == "human":
            self.render()
        return np.asarray(obs), self._info()

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = np.clip(check_action(action), -1.0, 1.0)
        self._key, k = jax.random.split(self._key)
        obs, self._state, reward, term, trunc, _ = self._step(k, self._state, denormalize_action(jnp.asarray(a), self.params), self.params)
        if self.render_mode == "human":
            self.render()
        return np.asarray(obs), float(reward), bool(term), bool(trunc), self._info()

    def _info(self) -> dict:
        return {k: np.asarray(v).item() for k, v in self._info_fn(self._state, self.params).items()}

    @property
    def state(self) -> scenario.EnvState:
        return self._state

    def render(self):
        if self._state is None or self.render_mode is None:
            return None
        from aifdrive.world import render

        frame = render.render_frame(self._state, self.params)
        if self.render_mode == "rgb_array":
            return frame
        self._show(frame)

    def _show(self, frame):
        import matplotlib.pyplot as plt

        if self._window is None:
            plt.ion()
            fig, ax = plt.subplots()
            ax.axis("off")
            self._window = (fig, ax.imshow(frame))
        fig, img = self._window
        img.set_data(frame)
        fig.canvas.draw_idle()
        plt.pause(1.0 / self.metadata["render_fps"])

    def close(self):
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None


def register() -> None:
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="aifdrive.world.gym_env:OccludedCrossingEnv", max_episode_steps=None)



