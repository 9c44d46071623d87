"""The PPO-LSTM training reward (the paper gives none): ``RewardConfig`` and its named terms.

One function, ``reward_terms``, serves the Gymnasium wrapper and the batched JAX training env, so both
training paths optimise the same reward.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax.numpy as jnp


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
    """The step's reward: the sum of its named terms."""
    return sum(terms.values())
