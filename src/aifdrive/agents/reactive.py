"""Reactive MPPI baseline (paper 4.5.1): the same planner and preferences as the active-inference
agent, reasoning only about a pedestrian it currently sees.

It has no belief: while the pedestrian is hidden it plans for an empty road. When the pedestrian is
visible it predicts it at constant velocity (velocity from consecutive measurements, smoothed), with
certainty. The epistemic term is off: with nothing believed hidden, there is nothing to find out; and so
is observation-aware planning: it plans for no hypothesis that a later observation could tell apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive import config
from aifdrive.agents import planner, preferences
from aifdrive.agents.base import Agent
from aifdrive.config import ranged
from aifdrive.world.params import EnvParams


@dataclass(frozen=True)
class TrackParams:
    vel_smoothing: float = ranged(0.5, 0.0, 1.0, doc="share of the old velocity estimate kept per step")
    # rule-based only: a speed cap while passing the occluder (0 disables: plain reactive)
    zone_start_x_m: float = ranged(-15.0, doc="ego-centre x where the slow zone starts")
    zone_end_x_m: float = ranged(14.0, doc="ego-centre x where it ends")
    zone_speed_mps: float = ranged(0.0, 0.0, 50.0, doc="speed cap in the zone; 0: no zone (reactive)")
    zone_decel_mps2: float = ranged(2.0, 0.0, 20.0, open_lo=True, doc="braking used to enter the zone at the cap")

    def __post_init__(self):
        if config.is_concrete(self):
            config.check_ranges(self)


config.register(TrackParams)


@dataclass(frozen=True)
class ReactiveParams:
    env: EnvParams = field(default_factory=EnvParams)
    planner: planner.PlannerParams = field(default_factory=lambda: planner.PlannerParams(crawl_speed_mps=2.0))
    prefs: preferences.Preferences = field(default_factory=lambda: preferences.Preferences(
        **preferences.PAPER_PREFERENCES, use_epistemic=False, observation_aware=False))
    track: TrackParams = field(default_factory=TrackParams)

    def to_dict(self) -> dict:
        return {f.name: config.to_dict(getattr(self, f.name)) for f in fields(self)}


config.register(ReactiveParams)


def make_params(env: EnvParams | None = None, **overrides) -> ReactiveParams:
    return config.route_overrides(ReactiveParams(env=env or EnvParams()), ("planner", "prefs", "track"), overrides)


class ReactiveState(NamedTuple):
    plan_mps2: jax.Array  # (T, 2)
    last_xy_m: jax.Array  # (2,) last measured pedestrian position
    vel_mps: jax.Array  # (2,) smoothed pedestrian velocity
    seen_before: jax.Array  # bool, the pedestrian was visible at the previous step


def init(key, params: ReactiveParams) -> ReactiveState:
    del key
    z2 = jnp.zeros(2, jnp.float32)
    return ReactiveState(jnp.zeros((params.planner.horizon, 2), jnp.float32), z2, z2, jnp.array(False))


def track(state: ReactiveState, obs, params: ReactiveParams):
    """Constant-velocity track of the visible pedestrian: (visible, position (2,), velocity (2,))."""
    visible = obs[6] > 0.5
    xy = obs[7:9]
    raw_v = (xy - state.last_xy_m) / params.env.dt_s
    a = params.track.vel_smoothing
    vel = jnp.where(visible & state.seen_before, a * state.vel_mps + (1 - a) * raw_v, 0.0)
    return visible, xy, vel


def zone_speed_cap(x_m, params: ReactiveParams):
    """Speed cap [m/s] at ego x: v_zone inside the zone, a braking curve before it, none elsewhere."""
    t = params.track
    before = jnp.sqrt(jnp.square(t.zone_speed_mps) + 2.0 * t.zone_decel_mps2 * jnp.maximum(t.zone_start_x_m - x_m, 0.0))
    cap = jnp.where(x_m > t.zone_end_x_m, jnp.inf, jnp.where(x_m >= t.zone_start_x_m, t.zone_speed_mps, before))
    return jnp.where(t.zone_speed_mps > 0, cap, jnp.inf)


def act(key, state: ReactiveState, obs, params: ReactiveParams):
    env, pp = params.env, params.planner
    visible, xy, vel = track(state, obs, params)
    t_s = env.dt_s * jnp.arange(1, pp.horizon + 1, dtype=jnp.float32)
    ped_xy = (xy[None] + vel[None] * t_s[:, None])[None]  # (1, T, 2)
    ped_weight = jnp.where(visible, 1.0, 0.0)[None]
    ego = planner.Ego(obs[0:2], obs[2:4], state.plan_mps2)
    res, terms, planned_xy = planner.plan_step(key, ego, planner.Pedestrians(ped_xy, ped_weight), pp, params.prefs, env)
    action = res.actions_mps2[0]
    # rule-based: never faster than the zone cap at the next position (the rule overrides the plan)
    cap = zone_speed_cap(obs[0] + obs[2] * env.dt_s, params)
    lon_cap = jnp.clip((cap - obs[2]) / env.dt_s, env.ego_accel_lon_min_mps2, env.ego_accel_lon_max_mps2)
    action = action.at[0].set(jnp.minimum(action[0], lon_cap))
    plan = res.actions_mps2.at[0].set(action)
    info = {
        "ped_tracked": visible, "ped_track_xy": xy, "ped_track_vel": vel, "planned_xy": planned_xy,
        "speed_cap_mps": jnp.minimum(cap, 1e3), "plan_cost": res.cost, **{f"efe_{k}": v for k, v in terms.items()},
    }  # fmt: skip
    return action, ReactiveState(plan, jnp.where(visible, xy, state.last_xy_m), vel, visible), info


def make(env: EnvParams | None = None, **overrides) -> Agent:
    return Agent(name="reactive", params=make_params(env, **overrides), init=init, act=act)
