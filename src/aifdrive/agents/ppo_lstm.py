"""PPO-LSTM baseline (paper 4.2): a model-free recurrent policy, trained with sb3-contrib, run in pure JAX.

The paper gives no training details, so every choice here is ours and named:

* observation: the world's observation vector (10,) unchanged in content (no belief, no world model;
  the LSTM carries the history), affinely rescaled by the fixed ``OBS_OFFSET`` / ``OBS_SCALE`` so that
  every entry is O(1). A fixed scale (not VecNormalize's running statistics) ports as two constants.
* action: the Gymnasium env's normalised action in [-1, 1]^2 (``denormalize_action`` maps it to m/s^2).
* reward: ``RewardConfig`` (progress, collision, goal, time, comfort), computed by ``reward_terms`` as a
  dict of named terms, both in the Gymnasium wrapper ``ShapedReward`` and in the batched JAX training
  env (``ppo_training.JaxVecEnv``): one function, so both paths train on the same reward.

Training needs torch and sb3-contrib (``pip install -e ".[rl]"``) and lives in ``ppo_training``; this
module imports without them. ``make(env_params)`` returns an ``Agent`` whose ``act`` runs the exported
actor (LSTM -> MLP -> Gaussian mean) in JAX, deterministic, from ``data/ppo_lstm/policy.npz``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Annotated, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import typer

from aifdrive.agents.base import Agent
from aifdrive.world import scenario
from aifdrive.world.gym_env import ENV_ID, denormalize_action
from aifdrive.world.params import EnvParams

DEFAULT_CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "data" / "ppo_lstm"
POLICY_FILE = "policy.npz"

# obs_scaled = (obs - OBS_OFFSET) / OBS_SCALE, per entry of the world's observation (scenario.OBS_NAMES).
# x: the route -25..40 m maps to about -1..1; vx: 0..25 m/s to -1..1.5; y to about +-1 over the road;
# accelerations to +-1 at the ego's limits; the pedestrian's measured x (about 9-16 m, 0 when hidden)
# to about 0.5-1; flags stay 0/1.
OBS_OFFSET = np.array([7.5, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], np.float32)
OBS_SCALE = np.array([32.5, 5.0, 10.0, 3.0, 6.0, 3.0, 1.0, 16.0, 5.0, 1.0], np.float32)


def scale_obs(obs):
    """World observation (..., 10) -> the policy's input (..., 10). NumPy or JAX."""
    return (obs - OBS_OFFSET) / OBS_SCALE


# ----------------------------------------------------------------------------------------------- reward


@dataclass(frozen=True)
class RewardConfig:
    """Per-step training reward = sum of the named terms of ``reward_terms`` (all unitless).

    Scale: a full run to the goal is worth ~6.5 (65 m) + goal bonus; one collision costs 10, i.e. the
    world's native ratio (progress [m] - 100 on collision) scaled by 0.1, so PPO's value targets are O(1).
    """

    progress_per_m: float = 0.1  # per metre of forward progress (x)
    collision_penalty: float = 10.0  # once, at the collision step
    goal_bonus: float = 1.0  # once, when the ego centre passes the goal line: stalling short of it pays less
    # every step, dt * this: waiting costs; 0.3 makes 10 s of waiting worth 30% of a collision (0.1 in a
    # first run gave a cautious driver that waited for 10-12 s, or timed out, rather than go around)
    time_penalty_per_s: float = 0.3
    accel_penalty: float = 0.005  # * ||a||^2 per step, a = normalised action in [-1, 1]^2 (comfort)
    jerk_penalty: float = 0.01  # * ||a_t - a_{t-1}||^2 per step, normalised actions (comfort: smoothness)
    timeout_penalty: float = 5.0  # once, when the step limit ends the episode short of the goal
    # The step limit (15 s) is part of the task, not an artefact: a run that has not passed by then has
    # failed. True: training sees the timeout as terminal (no value bootstrap past it); with bootstrapping,
    # a first 300k-step run learnt to wait, and 40% of its evaluation runs timed out.
    timeout_terminal: bool = True

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def reward_terms(x_prev_m, x_m, collided, reached_goal, timed_out, action, prev_action, cfg: RewardConfig,
                 dt_s: float) -> dict:  # fmt: skip
    """Named reward terms of one step (scalars, or any common batch shape; NumPy or JAX).

    x_prev_m, x_m: ego centre x before / after the step [m]; collided, reached_goal, timed_out: the
    step's outcome (bool, true only on the step it happens; timed_out = the env's ``truncated``);
    action, prev_action: normalised (..., 2) in [-1, 1].
    """
    act = jnp.asarray(action, jnp.float32)
    d_act = act - jnp.asarray(prev_action, jnp.float32)
    return {
        "progress": cfg.progress_per_m * (jnp.asarray(x_m) - jnp.asarray(x_prev_m)),
        "collision": -cfg.collision_penalty * jnp.asarray(collided, jnp.float32),
        "goal": cfg.goal_bonus * jnp.asarray(reached_goal, jnp.float32),
        "time": -cfg.time_penalty_per_s * dt_s * jnp.ones_like(jnp.asarray(x_m, jnp.float32)),
        "accel": -cfg.accel_penalty * jnp.sum(act**2, axis=-1),
        "jerk": -cfg.jerk_penalty * jnp.sum(d_act**2, axis=-1),
        "timeout": -cfg.timeout_penalty * jnp.asarray(timed_out, jnp.float32),
    }


def total_reward(terms: dict):
    return sum(terms.values())


class ShapedReward(gym.Wrapper):
    """Replaces the env's reward by ``RewardConfig``'s; puts the named terms into ``info['reward_terms']``.

    With ``cfg.timeout_terminal`` a timeout is reported as ``terminated`` (and ``info['timed_out']``).
    """

    def __init__(self, env: gym.Env, cfg: RewardConfig = RewardConfig()):
        super().__init__(env)
        self.cfg = cfg
        self._x_m = 0.0
        self._prev_action = np.zeros(2, np.float32)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._x_m, self._prev_action = float(obs[0]), np.zeros(2, np.float32)
        return obs, info

    def step(self, action):
        a = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        obs, _, term, trunc, info = self.env.step(a)
        params = self.env.unwrapped.params
        terms = reward_terms(self._x_m, float(obs[0]), info["collided"], info["reached_goal"], trunc, a,
                             self._prev_action, self.cfg, params.dt_s)  # fmt: skip
        terms = {k: float(v) for k, v in terms.items()}
        self._x_m, self._prev_action = float(obs[0]), a
        info = {**info, "reward_terms": terms, "timed_out": bool(trunc)}
        if self.cfg.timeout_terminal:
            term, trunc = term or trunc, False
        return obs, float(sum(terms.values())), term, trunc, info


class ScaledObs(gym.ObservationWrapper):
    """The policy's fixed observation scaling (``scale_obs``)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        low, high = scale_obs(env.observation_space.low), scale_obs(env.observation_space.high)
        self.observation_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)

    def observation(self, obs):
        return scale_obs(np.asarray(obs, np.float32)).astype(np.float32)


def make_gym_env(mode: str = "random", reward: RewardConfig = RewardConfig(), **world_params) -> gym.Env:
    """The registered Gymnasium env with the training reward and observation scaling (the reference path)."""
    import aifdrive  # noqa: F401  (registers ENV_ID)

    return ScaledObs(ShapedReward(gym.make(ENV_ID, mode=mode, **world_params), reward))


# ------------------------------------------------------------------------------------------ JAX policy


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
    path = Path(checkpoint_dir) / POLICY_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no PPO-LSTM policy at {path}; train one with `aifdrive train-ppo` or pass checkpoint_dir")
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


# ------------------------------------------------------------------------------------------ evaluation


def rollout_outcomes(agent: Agent, env_params: EnvParams, keys) -> dict:
    """Episodes as ``vmap`` over keys (n,) of one ``lax.scan`` each, under ``env_params``.

    Returns per-episode arrays (n,): collided, reached_goal, pass_time_s (NaN unless reached),
    min_distance_m, min_ttc_s. Compiled once per agent (and max_steps): modes are parameter values.
    """
    return _rollouts(agent.init, agent.act, int(env_params.max_steps), agent.params, env_params, keys)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _rollouts(init, act, max_steps: int, agent_params, env_params: EnvParams, keys) -> dict:
    def episode(key):
        k_reset, k_agent, k_steps = jax.random.split(key, 3)
        obs, env_state = scenario.reset(k_reset, env_params)
        carry0 = (obs, env_state, init(k_agent, agent_params), jnp.inf, jnp.asarray(env_params.ttc_cap_s, jnp.float32))

        def body(carry, k):
            obs, s, a_state, d_min, ttc_min = carry
            k_act, k_env = jax.random.split(k)
            action, a_state, _ = act(k_act, a_state, obs, agent_params)
            obs, s, _, _, _, info = scenario.step(k_env, s, action, env_params)
            return (obs, s, a_state, jnp.minimum(d_min, info["distance_m"]), jnp.minimum(ttc_min, info["ttc_s"])), None

        (_, s, _, d_min, ttc_min), _ = jax.lax.scan(body, carry0, jax.random.split(k_steps, max_steps))
        return {
            "collided": s.collided, "reached_goal": s.reached_goal,
            "pass_time_s": jnp.where(s.reached_goal, s.step * env_params.dt_s, jnp.nan),
            "min_distance_m": d_min, "min_ttc_s": ttc_min,
        }  # fmt: skip

    return jax.vmap(episode)(keys)


def summarize(outcomes: dict) -> dict:
    """Per-episode outcomes -> CR, PR, timeout rate, PT/MD/TTC over successful runs, with standard errors."""
    col = np.asarray(outcomes["collided"], float)
    goal = np.asarray(outcomes["reached_goal"], bool)
    n = col.size

    def mean_se(x):
        x = np.asarray(x, float)
        if x.size == 0:
            return None, None
        return float(x.mean()), float(x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else 0.0

    cr = float(col.mean())
    out = {"episodes": n, "collision_rate": cr, "collision_rate_se": float(np.sqrt(cr * (1 - cr) / n)),
           "pass_rate": float(goal.mean()), "timeout_rate": float((~goal & (col == 0)).mean())}  # fmt: skip
    for name in ("pass_time_s", "min_distance_m", "min_ttc_s"):
        out[name], out[name + "_se"] = mean_se(np.asarray(outcomes[name])[goal])
    return out


def evaluate(agent: Agent, modes=None, episodes_per_mode: int = 120, seed: int = 0, **world_params) -> dict:
    """Summaries per behaviour mode and pooled: {mode: summarize(...), "all": ...}."""
    from aifdrive.world.params import MODES, make_params

    modes = MODES if modes is None else modes
    per_mode, pooled = {}, []
    for i, mode in enumerate(modes):
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), i), episodes_per_mode)
        out = jax.device_get(rollout_outcomes(agent, make_params(mode, **world_params), keys))
        per_mode[mode], pooled = summarize(out), pooled + [out]
    per_mode["all"] = summarize({k: np.concatenate([o[k] for o in pooled]) for k in pooled[0]})
    return per_mode


# ------------------------------------------------------------------------------------ training (torch)


def train(timesteps: int, seed: int = 0, out_dir: Path | str = "runs/ppo_lstm", **kwargs) -> Path:
    """Train RecurrentPPO; see ``aifdrive.agents.ppo_training.train`` (needs the ``rl`` extra)."""
    try:
        from aifdrive.agents import ppo_training
    except ImportError as e:  # torch / sb3-contrib missing
        raise ImportError(f"PPO-LSTM training needs torch and sb3-contrib: pip install -e '.[rl]' ({e})") from e
    return ppo_training.train(timesteps=timesteps, seed=seed, out_dir=out_dir, **kwargs)


DEFAULT_TIMESTEPS = 1_000_000  # the shipped checkpoint's budget


def train_ppo(
    timesteps: Annotated[int, typer.Option(help="total environment steps")] = DEFAULT_TIMESTEPS,
    seed: Annotated[int, typer.Option(help="training seed (torch init, env keys, sampling)")] = 0,
    out: Annotated[Path, typer.Option(help="output folder: model.zip, policy.npz, config.json, curve.csv/png")] = Path(
        "runs/ppo_lstm"
    ),
) -> None:
    """Train the PPO-LSTM baseline (RecurrentPPO, random behaviour mode per episode) and export its JAX policy."""
    path = train(timesteps=timesteps, seed=seed, out_dir=out)
    print(f"PPO-LSTM written to {path}")
