"""The active-inference driver: belief updating (RBPF with Conditional Reset) + planning as inference
(MPPI-CEM minimising expected free energy over a belief augmented by Hypothesis Injection).

    agent = make(env_params, rho_h=0.3, b0=0.8)
    state = agent.init(key, agent.params)
    action_mps2, state, info = agent.act(key, state, obs, agent.params)

``act`` is pure and jit-able: a whole episode is one ``lax.scan``, a batch of episodes a ``vmap``.
``info`` explains the decision: B_t(z_p), the particles, the planned ego trajectory, each EFE term.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive import config
from aifdrive.agents import belief as belief_lib
from aifdrive.agents import detections
from aifdrive.agents import prior
from aifdrive.agents import efe, hypotheses, planner, preferences
from aifdrive.agents import explain as explain_lib
from aifdrive.agents.base import Agent
from aifdrive.world import scenario
from aifdrive.world.params import EnvParams


@dataclass(frozen=True)
class AIFParams:
    """Everything the agent assumes and every knob it has; sub-parameters are pytrees themselves. Every default is
    a field default of its sub-parameter's dataclass (``BeliefParams``, ``PlannerParams``, ``Preferences``,
    ``HypothesisParams``); the paper's open-loop planner is the preset ``OPEN_LOOP``."""

    env: EnvParams = field(default_factory=EnvParams)
    belief: belief_lib.BeliefParams = field(default_factory=belief_lib.BeliefParams)
    planner: planner.PlannerParams = field(default_factory=planner.PlannerParams)
    prefs: preferences.Preferences = field(default_factory=preferences.Preferences)
    hyp: hypotheses.HypothesisParams = field(default_factory=hypotheses.HypothesisParams)

    def to_dict(self) -> dict:
        return {f.name: config.to_dict(getattr(self, f.name)) for f in fields(self)}


config.register(AIFParams)


def make_params(env: EnvParams | None = None, **overrides) -> AIFParams:
    """AIFParams with any field of any sub-parameter set by its name (e.g. ``rho_h=0``, ``b0=0.2``,
    ``n_particles=300``, ``use_conditional_reset=False``, ``use_epistemic=False``)."""
    env = env or EnvParams()
    if config.is_concrete(env):
        efe.check_eye_above_occluder(env)
    params = config.route_overrides(AIFParams(env=env), ("belief", "planner", "prefs", "hyp"), overrides)
    if config.is_concrete(env) and int(belief_lib.latency_steps(params.belief, env)) > MAX_LATENCY_STEPS:
        raise ValueError(f"latency_s must be at most {MAX_LATENCY_STEPS} steps of dt_s = {env.dt_s:g} s "
                         f"([0, {MAX_LATENCY_STEPS * env.dt_s:g}] s); got {params.belief.latency_s:g}")
    return params


MAX_LATENCY_STEPS = 15  # the ego positions the agent keeps (AIFState.ego_xy_hist_m): a detection's age at most


# The overrides that give the paper's open-loop planner: observation-aware planning, the standing prior and the noise
# reading off, and every passing option at its off value, on the open-loop planners' 0.4 s grid, with that planner's
# filter (measurement noise 0.2 m; docs/model.md) and the paper's speed and collision price (PAPER_PREFERENCES); its
# behaviour is tested in scripted situations (tests/test_behaviour.py).
OPEN_LOOP = dict(observation_aware=False, standing_prior=False, lateral_primitive_share=0.0, crawl_speed_mps=0.0,
                 surge_until_settled=False, ahead_absorbing=True, lane_free_ahead_m=0.0, settled_rollout_factor=1.0,
                 standing_rollout_stands=False, standoff_flat=False, edge_margin_m=0.25,
                 runner_speed_mps=0.0, returner_speed_mps=0.0, meas_std_m=0.2, noise_window=0,
                 **preferences.PAPER_PREFERENCES)  # fmt: skip


class AIFState(NamedTuple):
    belief: belief_lib.Belief
    plan_mps2: jax.Array  # (T, 2) last plan, warm start of the next
    step: jax.Array  # int
    still_xy_m: jax.Array  # (2,) where the pedestrian's current standing began (detections.settle)
    standing_s: jax.Array  # () how long it has been seen standing there
    noise: detections.NoiseTrack  # the sensor's noise read from the detections (belief.adapt_noise)
    ego_xy_hist_m: jax.Array  # (MAX_LATENCY_STEPS + 1, 2) the ego's last positions, newest first: where each detection was taken


def init(key, params: AIFParams) -> AIFState:
    return AIFState(
        belief=prior.init(key, params.env, params.belief),
        plan_mps2=jnp.zeros((params.planner.horizon, 2), jnp.float32),
        step=jnp.array(0, jnp.int32),
        still_xy_m=jnp.zeros(2, jnp.float32),
        standing_s=jnp.zeros((), jnp.float32),
        noise=detections.init_noise_track(params.belief),
        ego_xy_hist_m=jnp.zeros((MAX_LATENCY_STEPS + 1, 2), jnp.float32),
    )


class _Step(NamedTuple):
    """One step's decision and what explaining it needs (``act``, ``explain``)."""

    action_mps2: jax.Array
    state: AIFState
    info: dict
    plan: planner.PlanResult
    ego_xy_m: jax.Array
    ego_v_mps: jax.Array
    bel: belief_lib.Belief
    ped_xy_m: jax.Array  # (N, T, 2) the rollouts the plan was scored against
    ped_weight: jax.Array  # (N,)
    seen_now: jax.Array  # (N,) each particle in view now
    expected: jax.Array  # (N,) its maneuver is the belief's own


def _step(key, state: AIFState, obs, params: AIFParams) -> _Step:
    k_upd, k_inj, k_roll, k_plan = jax.random.split(key, 4)
    env, pp = params.env, params.planner
    ego_xy, ego_v = obs[0:2], obs[2:4]
    # a detection latency_s old was taken from where the ego was then: the filter reads it from there and tracks the
    # pedestrian as it was then; the planner extrapolates the particles to now (belief.extrapolate)
    hist = jnp.concatenate([ego_xy[None], state.ego_xy_hist_m[:-1]])
    hist = jnp.where(state.step == 0, jnp.broadcast_to(ego_xy, hist.shape), hist)
    lag = belief_lib.latency_steps(params.belief, env)
    obs_then = obs.at[0:2].set(hist[jnp.minimum(lag, MAX_LATENCY_STEPS)])
    noise, bp = detections.adapt_noise(state.noise, obs_then, env, params.belief)
    still_xy, standing_s, bp = detections.settle(state.still_xy_m, state.standing_s, obs_then, env, bp)
    bel_then = belief_lib.update(k_upd, state.belief, obs_then, env, bp)
    bel = belief_lib.extrapolate(bel_then, lag, params.belief, env)
    # B'_t: the planner's temporary copy with injected maneuvers; the belief itself is untouched
    maneuver, onset_s = hypotheses.inject(k_inj, bel.mean.shape[0], params.hyp)
    seen_now = scenario.visible(ego_xy, bel.mean[:, :2], env)
    imagined = hypotheses.Imagined(maneuver, onset_s, seen_now, detections.settled(standing_s, params.belief))
    speeds = hypotheses.maneuver_speeds(k_roll, bel, imagined, params.hyp)
    ped_xy = hypotheses.rollout_particles(bel, speeds, pp.horizon, params.belief, env)
    ped_weight = jnp.exp(bel.log_w) * bel.z
    expected = maneuver == hypotheses.NORMAL
    peds = planner.Pedestrians(ped_xy, ped_weight, seen_now, expected)
    res, terms, planned_xy = planner.plan_step(k_plan, planner.Ego(ego_xy, ego_v, state.plan_mps2), peds, pp,
                                               params.prefs, env)  # fmt: skip
    info = {
        "presence_belief": belief_lib.presence_probability(bel),
        "particles_xy": bel.mean[:, :2],
        "particles_weight": jnp.exp(bel.log_w),
        "particles_z": bel.z,
        "planned_xy": planned_xy,
        "plan_cost": res.cost,
        "maneuver": maneuver,
        **{f"efe_{k}": v for k, v in terms.items()},
    }
    new_state = AIFState(bel_then, res.actions_mps2, state.step + 1, still_xy, standing_s, noise, hist)
    return _Step(res.actions_mps2[0], new_state, info, res, ego_xy, ego_v, bel, ped_xy, ped_weight, seen_now, expected)


def act(key, state: AIFState, obs, params: AIFParams):
    """Update the belief with ``obs`` (10,), plan, return (action (2,) [m/s^2], state, info)."""
    s = _step(key, state, obs, params)
    return s.action_mps2, s.state, s.info


N_TOP = 4  # candidates the episode page draws beside the plan


def explain(key, state: AIFState, obs, params: AIFParams):
    """``act``, with what the episode page needs in info (``agents.explain``): the best ``N_TOP`` candidates
    of the last sample set (``top_xy``, ``top_cost``, ``top_efe_<term>``), the runner-up (``runner_up_xy``,
    its first action, ``runner_up_cost``, ``runner_up_efe_<term>``), each particle's mode
    (``particles_crossing``) and the share of the z=1 weight in the truck's shadow (``hidden_share``). The
    same action as ``act``; ``aifdrive bench`` times ``act``, so this scoring stays off the benchmarked step."""
    s = _step(key, state, obs, params)
    peds = planner.Pedestrians(s.ped_xy_m, s.ped_weight, s.seen_now, s.expected)
    cost_fn = planner.plan_costs(planner.Ego(s.ego_xy_m, s.ego_v_mps), peds, params.prefs, params.env)
    alt = explain_lib.alternatives(s.plan, cost_fn, s.ego_xy_m, s.ego_v_mps, params.env, N_TOP)
    w = s.ped_weight
    info = {
        **s.info,
        "particles_crossing": s.bel.crossing,
        "hidden_share": jnp.sum(w * ~s.seen_now) / jnp.maximum(jnp.sum(w), 1e-30),
        "top_xy": alt.top_xy_m,
        "top_cost": alt.top_cost,
        **{f"top_efe_{k}": v for k, v in alt.top_terms.items()},
        "runner_up_xy": alt.runner_up_xy_m,
        "runner_up_lon_mps2": alt.runner_up_action_mps2[0],
        "runner_up_lat_mps2": alt.runner_up_action_mps2[1],
        "runner_up_cost": alt.runner_up_cost,
        **{f"runner_up_efe_{k}": v for k, v in alt.runner_up_terms.items()},
    }
    return s.action_mps2, s.state, info


def make(env: EnvParams | None = None, **overrides) -> Agent:
    return Agent(name="active_inference", params=make_params(env, **overrides), init=init, act=act, explain=explain)
