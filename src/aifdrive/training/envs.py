"""The PPO-LSTM training envs: the world's ``scenario.reset/step`` with the training reward
(``reward.step_reward_terms``, either named configuration) and the policy's observation scaling (``ppo_lstm.scale_obs``).

Two interchangeable backends for ``make_vec_env``:
* ``"jax"``: ``JaxVecEnv``, all envs stepped (and auto-reset) in one jitted vmap call, against a jit
  dispatch and host transfers per env step for the Gymnasium class, which would otherwise be the
  training bottleneck.
* ``"gym"``: the registered Gymnasium env (``make_gym_env``) in a DummyVecEnv: the reference path.
"""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from aifdrive.agents.ppo_lstm import scale_obs
from aifdrive.training.reward import make_reward, step_reward_terms, total_reward
from aifdrive.world import scenario
from aifdrive.world.gym_env import ENV_ID, denormalize_action
from aifdrive.world.params import EnvParams, make_params

# ---------------------------------------------------------------------------------------- Gymnasium


class ShapedReward(gym.Wrapper):
    """Replaces the env's reward by ``cfg``'s (a ``reward.REWARDS`` configuration); puts the named terms
    into ``info['reward_terms']``.

    With ``cfg.timeout_terminal`` a timeout is reported as ``terminated`` (and ``info['timed_out']``).
    """

    def __init__(self, env: gym.Env, cfg=None):
        super().__init__(env)
        self.cfg = make_reward() if cfg is None else cfg
        self._prev_action = np.zeros(2, np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._prev_action = np.zeros(2, np.float32)
        return obs, info

    def step(self, action):
        a = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        prev = self.env.unwrapped.state
        obs, _, term, trunc, info = self.env.step(a)
        terms = step_reward_terms(self.cfg, prev, self.env.unwrapped.state, trunc, a, self._prev_action,
                                  self.env.unwrapped.params)  # fmt: skip
        terms = {k: float(v) for k, v in terms.items()}
        self._prev_action = a
        info = {**info, "reward_terms": terms, "timed_out": bool(trunc)}
        if self.cfg.timeout_terminal:
            term, trunc = term or trunc, False
        return obs, float(total_reward(terms)), term, trunc, info


class ScaledObs(gym.ObservationWrapper):
    """The policy's fixed observation scaling (``scale_obs``)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        low, high = scale_obs(env.observation_space.low), scale_obs(env.observation_space.high)
        self.observation_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)

    def observation(self, obs):
        return scale_obs(np.asarray(obs, np.float32)).astype(np.float32)


class EpisodeTerms(gym.Wrapper):
    """Adds the summed reward terms and the outcome flags to the final step's info (as ``JaxVecEnv``)."""

    def reset(self, **kwargs):
        self._sums = {}
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        for k, v in info["reward_terms"].items():
            self._sums[k] = self._sums.get(k, 0.0) + v
        if term or trunc:
            info = {**info, "episode_terms": dict(self._sums), "is_success": bool(info["reached_goal"])}
        return obs, r, term, trunc, info


def make_gym_env(mode: str = "random", reward=None, **world_params) -> gym.Env:
    """The registered Gymnasium env with the training reward and observation scaling (the reference path)."""
    import aifdrive  # noqa: F401  (registers ENV_ID)

    return ScaledObs(ShapedReward(gym.make(ENV_ID, mode=mode, **world_params), reward))


# -------------------------------------------------------------------------------------------- JAX


def _reset_one(key, env_params: EnvParams):
    obs, state = scenario.reset(key, env_params)
    return scale_obs(obs), state


def _step_one(key, state, prev_action, action, env_params: EnvParams, cfg):
    """One env step with auto-reset: (outputs dict, next state, next previous action)."""
    k_step, k_reset = jax.random.split(key)
    a = jnp.clip(action, -1.0, 1.0)
    obs, new, _, term, trunc, info = scenario.step(k_step, state, denormalize_action(a, env_params), env_params)
    terms = step_reward_terms(cfg, state, new, trunc, a, prev_action, env_params)
    done = term | trunc
    obs0, s0 = scenario.reset(k_reset, env_params)
    nxt = jax.tree.map(lambda r, n: jnp.where(done, r, n), s0, new)
    out = {"obs": scale_obs(jnp.where(done, obs0, obs)), "final_obs": scale_obs(obs), "terms": terms,
           "term": term, "trunc": trunc, "collided": new.collided, "reached_goal": new.reached_goal,
           "t_s": info["t_s"]}  # fmt: skip
    return out, nxt, jnp.where(done, 0.0, a)


# module-level jits: every JaxVecEnv of the same size and reward shares one compilation
_reset_all = jax.jit(jax.vmap(_reset_one, in_axes=(0, None)))


@partial(jax.jit, static_argnames=("cfg",))
def _step_all(key, states, prev_actions, actions, env_params: EnvParams, cfg):
    key, k = jax.random.split(key)
    keys = jax.random.split(k, actions.shape[0])
    out, states, prev_actions = jax.vmap(_step_one, in_axes=(0, 0, 0, 0, None, None))(
        keys, states, prev_actions, actions, env_params, cfg
    )
    return key, out, states, prev_actions


class JaxVecEnv(VecEnv):
    """``n_envs`` worlds stepped together in one jitted call; sb3 auto-reset and info conventions.

    Each finished episode's info carries ``episode`` {r, l}, ``is_success``, ``collided``,
    ``reached_goal``, ``t_s``, ``episode_terms`` (summed reward terms) and ``terminal_observation``.
    """

    render_mode = None

    def __init__(self, n_envs: int, env_params: EnvParams, reward, seed: int = 0):
        high = np.array([1e3, 1e3, 100, 100, 100, 100, 1, 1e3, 1e3, 1], np.float32)
        low = np.where(np.isin(np.arange(scenario.OBS_SIZE), [6, 9]), 0.0, -high).astype(np.float32)
        obs_space = spaces.Box(scale_obs(low).astype(np.float32), scale_obs(high).astype(np.float32), dtype=np.float32)
        super().__init__(n_envs, obs_space, spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32))
        self.env_params, self.reward = env_params, reward
        self._key = jax.random.PRNGKey(seed)
        self._actions = None
        self._states = None

    def seed(self, seed: int | None = None):
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        return [seed] * self.num_envs

    def reset(self):
        self._key, k = jax.random.split(self._key)
        obs, self._states = _reset_all(jax.random.split(k, self.num_envs), self.env_params)
        self._prev = jnp.zeros((self.num_envs, 2), jnp.float32)
        self._ep_ret = np.zeros(self.num_envs)
        self._ep_len = np.zeros(self.num_envs, int)
        self._ep_terms = None
        return np.array(obs)  # a writable copy: torch warns on read-only arrays

    def step_async(self, actions):
        self._actions = jnp.asarray(actions, jnp.float32).reshape(self.num_envs, 2)

    def step_wait(self):
        self._key, out, self._states, self._prev = _step_all(self._key, self._states, self._prev, self._actions,
                                                             self.env_params, self.reward)  # fmt: skip
        out = {k: np.array(v) if not isinstance(v, dict) else v for k, v in jax.device_get(out).items()}
        terms = {k: np.asarray(v, np.float64) for k, v in out["terms"].items()}
        rewards = total_reward(terms)
        self._ep_terms = terms if self._ep_terms is None else {k: self._ep_terms[k] + v for k, v in terms.items()}
        self._ep_ret += rewards
        self._ep_len += 1
        dones = out["term"] | out["trunc"]
        infos = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {
                "episode": {"r": float(self._ep_ret[i]), "l": int(self._ep_len[i])},
                "is_success": bool(out["reached_goal"][i]), "collided": bool(out["collided"][i]),
                "reached_goal": bool(out["reached_goal"][i]), "t_s": float(out["t_s"][i]),
                "episode_terms": {k: float(v[i]) for k, v in self._ep_terms.items()},
                "terminal_observation": out["final_obs"][i],
                "timed_out": bool(out["trunc"][i]),
                # sb3 bootstraps the value past a truncation unless the timeout counts as terminal
                "TimeLimit.truncated": bool(out["trunc"][i] and not out["term"][i] and not self.reward.timeout_terminal),
            }  # fmt: skip
            self._ep_ret[i], self._ep_len[i] = 0.0, 0
            for v in self._ep_terms.values():
                v[i] = 0.0
        return out["obs"], rewards.astype(np.float32), dones, infos

    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs)] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))


def make_vec_env(backend: str, n_envs: int, mode: str, reward, seed: int) -> VecEnv:
    """``n_envs`` training envs of ``mode`` on ``backend`` ("jax" or "gym"), seeded with ``seed``."""
    if backend == "jax":
        return JaxVecEnv(n_envs, make_params(mode), reward, seed=seed)
    if backend == "gym":
        venv = DummyVecEnv([lambda: Monitor(EpisodeTerms(make_gym_env(mode, reward)))] * n_envs)
        venv.seed(seed)
        return venv
    raise ValueError(f"backend must be 'jax' or 'gym'; got {backend!r}")
