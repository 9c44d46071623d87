"""PPO-LSTM baseline (paper 4.2): a model-free recurrent policy, run in pure JAX.

``make(env_params)`` returns an ``Agent`` whose ``act`` runs the exported actor (LSTM -> MLP -> Gaussian
mean) in JAX, deterministic, from ``data/ppo_lstm/policy.npz`` (or ``checkpoint_dir``):

* observation: the world's observation vector (10,) unchanged in content (no belief, no world model;
  the LSTM carries the history), affinely rescaled by the fixed ``OBS_OFFSET`` / ``OBS_SCALE`` so that
  every entry is O(1). A fixed scale (not VecNormalize's running statistics) ports as two constants.
* action: the Gymnasium env's normalised action in [-1, 1]^2 (``denormalize_action`` maps it to m/s^2).

Training (torch, sb3-contrib: the ``rl`` extra) lives in ``aifdrive.training``; this module imports
without it.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive.agents.base import Agent
from aifdrive.world.gym_env import denormalize_action
from aifdrive.world.params import EnvParams

PACKAGE_DIR = Path(__file__).resolve().parent.parent
DEFAULT_CHECKPOINT_DIR = PACKAGE_DIR / "data" / "ppo_lstm"
POLICY_FILE = "policy.npz"
# a checkpoint folder inside the installed package, as a run records it: the same string in every checkout,
# so a run made in one checkout resumes in another ("aifdrive:data/ppo_lstm")
PACKAGE_PREFIX = "aifdrive:"


def portable_dir(checkpoint_dir: Path | str) -> str:
    """How a run records ``checkpoint_dir``: ``aifdrive:<path in the package>`` for a folder inside the
    package (the shipped policies), else its absolute path."""
    d = checkpoint_path(checkpoint_dir).resolve()
    return PACKAGE_PREFIX + d.relative_to(PACKAGE_DIR).as_posix() if d.is_relative_to(PACKAGE_DIR) else str(d)


def checkpoint_path(checkpoint_dir: Path | str) -> Path:
    """The folder ``checkpoint_dir`` names (``portable_dir``'s inverse; any other path as it is)."""
    s = str(checkpoint_dir)
    return PACKAGE_DIR / s.removeprefix(PACKAGE_PREFIX) if s.startswith(PACKAGE_PREFIX) else Path(s)

# obs_scaled = (obs - OBS_OFFSET) / OBS_SCALE, per entry of the world's observation (scenario.OBS_NAMES).
# x: the route -25..40 m maps to about -1..1; vx: 0..25 m/s to -1..1.5; y to about +-1 over the road;
# accelerations to +-1 at the ego's limits; the pedestrian's measured x (about 9-16 m, 0 when hidden)
# to about 0.5-1; flags stay 0/1.
OBS_OFFSET = np.array([7.5, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], np.float32)
OBS_SCALE = np.array([32.5, 5.0, 10.0, 3.0, 6.0, 3.0, 1.0, 16.0, 5.0, 1.0], np.float32)


def scale_obs(obs):
    """World observation (..., 10) -> the policy's input (..., 10). NumPy or JAX."""
    return (obs - OBS_OFFSET) / OBS_SCALE


class PolicyParams(NamedTuple):
    """The exported actor. H = LSTM hidden size, D = 10 observation entries, torch layouts.

    lstm_w_ih (4H, D), lstm_w_hh (4H, H), lstm_b (4H,) = b_ih + b_hh, gate order i, f, g, o (torch);
    mlp_w / mlp_b: the actor MLP's layers, weight (out, in); action_w (2, last), action_b (2,);
    obs_offset, obs_scale (D,).
    """

    obs_offset: jax.Array
    obs_scale: jax.Array
    lstm_w_ih: jax.Array
    lstm_w_hh: jax.Array
    lstm_b: jax.Array
    mlp_w: tuple
    mlp_b: tuple
    action_w: jax.Array
    action_b: jax.Array


class LSTMState(NamedTuple):
    h: jax.Array  # (H,)
    c: jax.Array  # (H,)


ACTIVATIONS = {"tanh": jnp.tanh, "relu": jax.nn.relu}


def load_policy(checkpoint_dir: Path | str = DEFAULT_CHECKPOINT_DIR) -> tuple[PolicyParams, str]:
    """Read ``policy.npz`` -> (PolicyParams, activation name)."""
    path = checkpoint_path(checkpoint_dir) / POLICY_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no PPO-LSTM policy at {path}; train one with `aifdrive train-ppo` "
                                "or pass checkpoint_dir")  # fmt: skip
    with np.load(path) as z:
        n_layers = int(z["mlp_n_layers"])
        params = PolicyParams(
            obs_offset=jnp.asarray(z["obs_offset"]), obs_scale=jnp.asarray(z["obs_scale"]),
            lstm_w_ih=jnp.asarray(z["lstm_w_ih"]), lstm_w_hh=jnp.asarray(z["lstm_w_hh"]),
            lstm_b=jnp.asarray(z["lstm_b_ih"] + z["lstm_b_hh"]),
            mlp_w=tuple(jnp.asarray(z[f"mlp_w{i}"]) for i in range(n_layers)),
            mlp_b=tuple(jnp.asarray(z[f"mlp_b{i}"]) for i in range(n_layers)),
            action_w=jnp.asarray(z["action_w"]), action_b=jnp.asarray(z["action_b"]),
        )  # fmt: skip
        activation = str(z["activation"])
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}; got {activation!r} in {path}")
    return params, activation


def lstm_cell(p: PolicyParams, state: LSTMState, x) -> LSTMState:
    """One torch-compatible LSTM step. x (D,) -> new (h, c), each (H,)."""
    gates = p.lstm_w_ih @ x + p.lstm_w_hh @ state.h + p.lstm_b
    i, f, g, o = jnp.split(gates, 4)
    c = jax.nn.sigmoid(f) * state.c + jax.nn.sigmoid(i) * jnp.tanh(g)
    return LSTMState(h=jax.nn.sigmoid(o) * jnp.tanh(c), c=c)


def policy_step(p: PolicyParams, state: LSTMState, obs, activation: str = "tanh"):
    """Raw world obs (10,) -> (Gaussian mean (2,) in normalised action units, unclipped; new LSTM state)."""
    state = lstm_cell(p, state, (obs - p.obs_offset) / p.obs_scale)
    z = state.h
    act_fn = ACTIVATIONS[activation]
    for w, b in zip(p.mlp_w, p.mlp_b):
        z = act_fn(w @ z + b)
    return p.action_w @ z + p.action_b, state


def collision_knob(reward: dict) -> tuple[str, float]:
    """(knob name, value) of the reward a checkpoint's config.json records (``training.reward``):
    ``collision_penalty`` for the legacy reward (no ``name``), ``collision_log_prob`` for the shared one."""
    if reward.get("name", "legacy") == "legacy":
        return "collision_penalty", float(reward["collision_penalty"])
    return "collision_log_prob", float(reward["prefs"]["collision_log_prob"])


class PPOLSTMParams(NamedTuple):
    env: EnvParams
    policy: PolicyParams


def make(env_params: EnvParams, checkpoint_dir: Path | str = DEFAULT_CHECKPOINT_DIR) -> Agent:
    """The trained PPO-LSTM as an ``Agent``: deterministic (the Gaussian mean), zero LSTM state at init.

    ``act`` info: ``action_norm`` (2,) the clipped normalised action, ``lstm_h`` (H,) the hidden state.
    """
    policy, activation = load_policy(checkpoint_dir)
    hidden = policy.lstm_w_hh.shape[1]

    def init(key, params: PPOLSTMParams) -> LSTMState:
        del key, params
        return LSTMState(h=jnp.zeros(hidden, jnp.float32), c=jnp.zeros(hidden, jnp.float32))

    def act(key, state: LSTMState, obs, params: PPOLSTMParams):
        del key  # deterministic
        mean, state = policy_step(params.policy, state, jnp.asarray(obs, jnp.float32), activation)
        a = jnp.clip(mean, -1.0, 1.0)
        return denormalize_action(a, params.env), state, {"action_norm": a, "lstm_h": state.h}

    return Agent(name="ppo_lstm", params=PPOLSTMParams(env_params, policy), init=init, act=act)
