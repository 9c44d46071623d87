"""The occluded-crossing world as pure functions: ``reset(key, params)`` and ``step(key, state, action, params)``.

The world holds no changing state of its own (gymnax style): everything is in ``EnvState``, every
constant in ``EnvParams``. Both functions jit and vmap over keys and over params. Once an episode has
terminated, ``step`` returns the same state again, so fixed-length ``lax.scan`` rollouts are safe.

Observation vector (paper 3.2.2), shape (10,), float32:
  0-5  ego x, y [m], vx, vy [m/s], ax, ay [m/s^2]
  6    o_p: pedestrian visible (0 / 1)
  7-8  measured pedestrian x, y [m] (0 when not visible)
  9    o_c: collision (0 / 1)
Entries 6-8 are the detector's report (``world.sensor``), where the sensor faults of ``EnvParams`` (all
off by default) act; the true state never depends on them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive.world import geometry, pedestrian, sensor
from aifdrive.world.params import EnvParams
from aifdrive.world.pedestrian import PedState

OBS_SIZE = 10
OBS_NAMES = ("ego_x_m", "ego_y_m", "ego_vx_mps", "ego_vy_mps", "ego_ax_mps2", "ego_ay_mps2",
             "ped_visible", "ped_x_meas_m", "ped_y_meas_m", "collided")  # fmt: skip


class EnvState(NamedTuple):
    ego_xy_m: jax.Array  # (2,) centre
    ego_v_mps: jax.Array  # (2,)
    ego_a_mps2: jax.Array  # (2,) realised acceleration of the last step
    ped: PedState
    step: jax.Array  # int, steps taken
    collided: jax.Array  # bool
    reached_goal: jax.Array  # bool
    ped_visible: jax.Array  # bool, the true o_p at the current state (before any sensor fault)
    det_history: sensor.DetectionHistory  # the true detections of the last steps, for a delayed report


def ego_size(params: EnvParams):
    return jnp.array([params.ego_length_m, params.ego_width_m])


def occluder(params: EnvParams):
    """(centre (2,), size (2,)) of the truck."""
    return jnp.array([params.occ_cx_m, params.occ_cy_m]), jnp.array([params.occ_length_m, params.occ_width_m])


def visible(ego_xy_m, point_xy_m, params: EnvParams):
    """f_v(ego, point): the driver's eye sees the point past the truck. Broadcasts over (..., 2)."""
    c, s = occluder(params)
    return geometry.is_visible(pedestrian.eye_xy(ego_xy_m, params), point_xy_m, c, s)


def ped_xy(ped: PedState):
    return jnp.stack([ped.x_m, ped.y_m], axis=-1)


def ped_distance_m(ego_xy_m, ped: PedState, params: EnvParams):
    """Distance [m] from the ego footprint to the pedestrian point (inf when there is none)."""
    d = geometry.point_box_distance(ped_xy(ped), ego_xy_m, ego_size(params))
    return jnp.where(ped.exists, d, jnp.inf)


def ped_centre_distance_m(ego_xy_m, ped: PedState):
    """Distance [m] from the ego centre to the pedestrian point (inf when there is none): the paper's
    MD; the harness's ``min_distance_m`` uses the footprint (``ped_distance_m``)."""
    d = jnp.linalg.norm(ped_xy(ped) - ego_xy_m, axis=-1)
    return jnp.where(ped.exists, d, jnp.inf)


def lane_line_y_m(params: EnvParams):
    """y [m] of the line between the ego lane and the oncoming lane (the ego lane's left edge)."""
    return params.road_right_edge_y_m + params.lane_width_m


def ttc_s(state: EnvState, params: EnvParams):
    """Time-to-collision [s] at current velocities, capped at ``ttc_cap_s`` (the cap when there is no pedestrian)."""
    ped = state.ped
    ttc = geometry.time_to_collision(
        state.ego_xy_m, state.ego_v_mps, ego_size(params), ped_xy(ped),
        jnp.stack([jnp.zeros_like(ped.vy_mps), ped.vy_mps]), params.collision_dist_m, params.ttc_cap_s,
    )  # fmt: skip
    return jnp.where(ped.exists, ttc, params.ttc_cap_s)


def observe(key, state: EnvState, params: EnvParams):
    """Observation vector (10,) of a state: the ego's own state now, the detector's report
    (``sensor.report``, its faults drawn from ``key``), the collision flag."""
    seen, meas = sensor.report(key, state.det_history, state.ego_xy_m, params)
    return jnp.concatenate([
        state.ego_xy_m, state.ego_v_mps, state.ego_a_mps2,
        seen[None].astype(jnp.float32), meas, state.collided[None].astype(jnp.float32),
    ]).astype(jnp.float32)  # fmt: skip


def _ped_visible(ego_xy_m, ped: PedState, params: EnvParams):
    return ped.exists & visible(ego_xy_m, ped_xy(ped), params)


def reset(key, params: EnvParams):
    """Start an episode: ego at its fixed start, a pedestrian sampled from the mode's distribution.

    Returns (obs (10,), EnvState).
    """
    k_ped, k_obs = jax.random.split(key)
    ped = pedestrian.sample(k_ped, params)
    ego_xy = jnp.array([params.ego_x0_m, params.ego_y0_m], jnp.float32)
    seen = _ped_visible(ego_xy, ped, params)
    state = EnvState(
        ego_xy_m=ego_xy,
        ego_v_mps=jnp.array([params.ego_vx0_mps, params.ego_vy0_mps], jnp.float32),
        ego_a_mps2=jnp.zeros(2, jnp.float32),
        ped=ped,
        step=jnp.array(0, jnp.int32),
        collided=jnp.array(False),
        reached_goal=jnp.array(False),
        ped_visible=seen,
        det_history=sensor.initial_history(seen, ped_xy(ped)),
    )
    return observe(k_obs, state, params), state


def clip_action(action_mps2, params: EnvParams):
    """Clip (longitudinal, lateral) acceleration [m/s^2] to the ego's limits. Shape (..., 2)."""
    lon = jnp.clip(action_mps2[..., 0], params.ego_accel_lon_min_mps2, params.ego_accel_lon_max_mps2)
    lat = jnp.clip(action_mps2[..., 1], -params.ego_accel_lat_max_mps2, params.ego_accel_lat_max_mps2)
    return jnp.stack([lon, lat], axis=-1)


def ego_step(xy_m, v_mps, action_mps2, params: EnvParams):
    """Ego kinematics: a point-mass double integrator in the road frame (semi-implicit Euler).

    Speed in [0, ego_speed_max]; |vy| <= min(ego_lat_speed_max, vx tan(ego_heading_max)), or
    |vy| <= ego_lat_speed_max with ``ego_point_mass`` (the paper's ego); the footprint stays between the
    road edges. Shapes (..., 2). Returns (xy, v, realised acceleration).
    Shared with the agents' internal models, so they predict the ego exactly as the world moves it.
    """
    dt = params.dt_s
    a = clip_action(action_mps2, params)
    vx = jnp.clip(v_mps[..., 0] + a[..., 0] * dt, 0.0, params.ego_speed_max_mps)
    vy_lim = params.ego_lat_speed_max_mps
    if not params.ego_point_mass:
        vy_lim = jnp.minimum(vy_lim, vx * jnp.tan(params.ego_heading_max_rad))
    vy = jnp.clip(v_mps[..., 1] + a[..., 1] * dt, -vy_lim, vy_lim)
    x = xy_m[..., 0] + vx * dt
    y_raw = xy_m[..., 1] + vy * dt
    half_w = 0.5 * params.ego_width_m
    y = jnp.clip(y_raw, params.road_right_edge_y_m + half_w, params.road_left_edge_y_m - half_w)
    vy = jnp.where(y == y_raw, vy, 0.0)  # stopped by the road edge
    v_new = jnp.stack([vx, vy], axis=-1)
    return jnp.stack([x, y], axis=-1), v_new, (v_new - v_mps) / dt


def step(key, state: EnvState, action_mps2, params: EnvParams):
    """Advance one step with action (longitudinal, lateral) acceleration [m/s^2], shape (2,).

    Returns (obs, state, reward, terminated, truncated, info). The reward is progress [m] minus
    100 on collision (the Gymnasium face; agents here plan on their own preferences).
    """
    action_mps2 = jnp.asarray(action_mps2, jnp.float32)
    if action_mps2.shape != (2,):
        raise ValueError(f"action must have shape (2,) (longitudinal, lateral acceleration); got {action_mps2.shape}")
    k_ped, k_obs = jax.random.split(key)
    done = state.collided | state.reached_goal
    xy, v, a = ego_step(state.ego_xy_m, state.ego_v_mps, action_mps2, params)
    ped = pedestrian.step(k_ped, state.ped, state.ego_xy_m[0], params)
    collided = ped.exists & (geometry.point_box_distance(ped_xy(ped), xy, ego_size(params)) < params.collision_dist_m)
    seen = _ped_visible(xy, ped, params)
    new = EnvState(
        ego_xy_m=xy, ego_v_mps=v, ego_a_mps2=a, ped=ped, step=state.step + 1,
        collided=collided, reached_goal=~collided & (xy[0] >= params.goal_x_m),
        ped_visible=seen, det_history=sensor.push(state.det_history, seen, ped_xy(ped)),
    )  # fmt: skip
    new = jax.tree.map(lambda old, nw: jnp.where(done, old, nw), state, new)
    terminated = new.collided | new.reached_goal
    truncated = ~terminated & (new.step >= params.max_steps)
    reward = jnp.where(done, 0.0, (new.ego_xy_m[0] - state.ego_xy_m[0]) - 100.0 * new.collided)
    return observe(k_obs, new, params), new, reward.astype(jnp.float32), terminated, truncated, info(new, params)


def info(state: EnvState, params: EnvParams) -> dict:
    """What an observer (not the agent) may know: the true pedestrian state, mode and parameters."""
    p = state.ped
    return {
        "t_s": state.step * params.dt_s,
        "ped_exists": p.exists, "ped_mode": p.mode, "ped_x_m": p.x_m, "ped_y_m": p.y_m,
        "ped_vy_mps": p.vy_mps, "ped_ay_mps2": p.ay_mps2, "ped_v_max_mps": p.v_max_mps,
        "ped_a_max_mps2": p.a_max_mps2, "ped_d_act_m": p.d_act_m, "ped_v_target_mps": p.v_target_mps,
        "ped_active": p.active, "ped_visible": state.ped_visible,
        "distance_m": ped_distance_m(state.ego_xy_m, p, params), "ttc_s": ttc_s(state, params),
        "collided": state.collided, "reached_goal": state.reached_goal,
    }  # fmt: skip
