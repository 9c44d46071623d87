"""The PPO-LSTM training rewards (the paper gives none), as named configurations (``REWARDS``).

* ``shared_preferences`` (``PreferenceReward``, the default for training): minus the active-inference
  agent's own per-step -log P_d (``agents.efe``) on the realised step, with the same ``Preferences``, so
  PPO-LSTM pays for the lane, the road edges, comfort and collision what the planners pay.
* ``legacy`` (``RewardConfig``): the shaped reward the shipped policy (``data/ppo_lstm``) was trained on,
  kept for the record.

``step_reward_terms`` serves the Gymnasium wrapper and the batched JAX training env, so both training
paths optimise the same reward.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

import jax.numpy as jnp

from aifdrive.agents.preferences import PAPER_PREFERENCES, SWITCHES, Preferences, collision_log_probs, ego_terms, gauss_nll
from aifdrive.agents.ppo_lstm import collision_knob  # noqa: F401  (what a checkpoint's reward knob is)


@dataclass(frozen=True)
class RewardConfig:
    """The legacy reward: per-step reward = sum of the named terms of ``reward_terms`` (all unitless).

    Scale: a full run to the goal is worth ~6.5 (65 m) + goal bonus; one collision costs 10, i.e. the
    world's native ratio (progress [m] - 100 on collision) scaled by 0.1, so PPO's value targets are O(1).
    """

    name: ClassVar[str] = "legacy"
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

    TERM_NAMES: ClassVar[tuple] = ("progress", "collision", "goal", "time", "accel", "jerk", "timeout")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)  # no "name": as the shipped policy's config.json records it


@dataclass(frozen=True)
class PreferenceReward:
    """Per-step reward = -``reward_per_nat`` * (the planner's -log P_d terms of the realised step).

    How the planner's terms translate to a realised step (``preference_terms``):
    * progress: the Gaussian speed term of vx, plus the cost-to-go priced per metre the step falls behind
      a drive at the desired speed (capped at the goal): -goal_log_prob_per_m * max(min(x_prev + v_d dt,
      goal) - x, 0). Summed over steps this is the planner's cost-to-go, except that being ahead in one
      step does not pay for being behind in another.
    * lane, edges: the planner's terms at the realised position; comfort: at the realised acceleration.
    * collision: o_c is the world's (hard) collision flag, not the planner's soft ramp: the safety margin
      is the planner's surrogate for an uncertain prediction, and a realised step has no uncertainty left.
      A step without collision costs -log P_d(o_c = 0) (~0). o_c is absorbing (the planner prices
      "collided by step k" at every later step), but a collision ends the episode: so the collision step
      is charged -log P_d(o_c = 1) plus, for each step left to the step limit, what the collided ego would
      pay standing where it stopped (-log P_d(o_c = 1), the speed and cost-to-go terms at standstill, its
      lane and edge terms), undiscounted. Ending the episode by a collision is then never cheaper than
      driving on, which a once-only penalty against per-step costs would make it.
    * the goal ends the task at no cost (the cost-to-go is capped there); a timeout adds nothing (every
      step short of the desired-speed drive has been charged already).
    ``reward_per_nat`` only scales (0.01: a 15 s standstill ~ -23, so PPO's value targets are O(10)).
    """

    name: ClassVar[str] = "shared_preferences"
    prefs: Preferences = field(default_factory=lambda: Preferences(**PAPER_PREFERENCES))
    reward_per_nat: float = 0.01
    timeout_terminal: bool = True  # as the legacy reward: the step limit is part of the task

    TERM_NAMES: ClassVar[tuple] = ("progress", "lane", "edges", "comfort", "collision")

    def to_dict(self) -> dict:
        return {"name": self.name, **dataclasses.asdict(self)}


REWARDS = {"shared_preferences": PreferenceReward, "legacy": RewardConfig}
DEFAULT_REWARD = "shared_preferences"


def make_reward(name: str = DEFAULT_REWARD, *, collision_log_prob: float | None = None,
                collision_penalty: float | None = None):
    """The reward configuration ``name`` with its collision knob set where given: ``collision_log_prob``
    (log P_d(o_c = 1), ``shared_preferences`` only) or ``collision_penalty`` (>= 0, ``legacy`` only).
    ValueError naming the option on bad input."""
    if name not in REWARDS:
        raise ValueError(f"--reward must be one of {', '.join(REWARDS)}; got {name!r}")
    if name == "legacy":
        if collision_log_prob is not None:
            raise ValueError("--collision-log-prob is the shared_preferences reward's; the legacy reward takes --collision-penalty")
        if collision_penalty is None:
            return RewardConfig()
        if not collision_penalty >= 0:  # also refuses nan
            raise ValueError(f"--collision-penalty must be >= 0; got {collision_penalty}")
        return RewardConfig(collision_penalty=float(collision_penalty))
    if collision_penalty is not None:
        raise ValueError("--collision-penalty is the legacy reward's; shared_preferences takes --collision-log-prob")
    if collision_log_prob is None:
        return PreferenceReward()
    try:
        return PreferenceReward(prefs=Preferences(**{**PAPER_PREFERENCES, "collision_log_prob": float(collision_log_prob)}))
    except ValueError as err:  # Preferences names its field and range
        raise ValueError(f"--collision-log-prob: {err}") from None


def reward_terms(x_prev_m, x_m, collided, reached_goal, timed_out, action, prev_action, cfg: RewardConfig,
                 dt_s: float) -> dict:  # fmt: skip
    """The legacy reward's named terms of one step (scalars, or any common batch shape; NumPy or JAX).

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


def _lost_m(x_prev_m, x_m, prefs: Preferences, env):
    """Metres the step falls behind a drive at the desired speed from x_prev (towards the goal)."""
    return jnp.maximum(jnp.minimum(x_prev_m + prefs.desired_speed_mps * env.dt_s, env.goal_x_m) - x_m, 0.0)


def preference_terms(x_prev_m, ego_xy_m, ego_v_mps, ego_a_mps2, collided, steps_left, cfg: PreferenceReward,
                     env) -> dict:  # fmt: skip
    """-log P_d terms [nats] of one realised step (``PreferenceReward``): x_prev_m (...) the ego x before
    the step; ego_xy_m, ego_v_mps, ego_a_mps2 (..., 2) after it (a: the realised acceleration);
    collided (...) bool, on the collision step; steps_left (...) steps from it to the step limit."""
    p = cfg.prefs
    ego = ego_terms(ego_xy_m[..., None, :], ego_v_mps[..., None, :], ego_a_mps2[..., None, :], p, env)
    ego = {k: v[..., 0] for k, v in ego.items()}  # a horizon of one step: no cost-to-go in "progress"
    ego["progress"] = ego["progress"] - p.goal_log_prob_per_m * _lost_m(x_prev_m, ego_xy_m[..., 0], p, env)
    log_p1, log_p0 = collision_log_probs(p)
    x = ego_xy_m[..., 0]
    standing = (gauss_nll(0.0, p.desired_speed_mps, p.speed_std_mps)
                - p.goal_log_prob_per_m * _lost_m(x, x, p, env))  # fmt: skip
    absorbed = -log_p1 + standing + ego["lane"] + ego["edges"]  # per step of the collided state
    collided = jnp.asarray(collided, bool)
    ego["collision"] = jnp.where(collided, -log_p1 + jnp.asarray(steps_left, jnp.float32) * absorbed, -log_p0)
    return {k: ego[k] if getattr(p, SWITCHES[k]) else jnp.zeros_like(ego[k]) for k in PreferenceReward.TERM_NAMES}


def step_reward_terms(cfg, prev, new, timed_out, action, prev_action, env) -> dict:
    """The named reward terms (rewards: higher is better) of the step ``prev`` -> ``new`` (world
    ``EnvState``s, or any object with their fields) under either configuration. action, prev_action:
    normalised (..., 2); timed_out: the env's ``truncated``."""
    if isinstance(cfg, RewardConfig):
        return reward_terms(prev.ego_xy_m[..., 0], new.ego_xy_m[..., 0], new.collided, new.reached_goal, timed_out,
                            action, prev_action, cfg, env.dt_s)  # fmt: skip
    nats = preference_terms(prev.ego_xy_m[..., 0], new.ego_xy_m, new.ego_v_mps, new.ego_a_mps2, new.collided,
                            env.max_steps - new.step, cfg, env)  # fmt: skip
    return {k: -cfg.reward_per_nat * v for k, v in nats.items()}


def total_reward(terms: dict):
    """The step's reward: the sum of its named terms."""
    return sum(terms.values())
