"""The hidden pedestrian: parameter sampling and lateral motion of the five behaviour modes (appendix B).

The pedestrian is a point that moves only laterally (+y: out from behind the truck, across the lanes).
Every step it picks a desired lateral velocity from its mode, then tracks it within its own
acceleration capability ``a_max`` and speed capability ``v_max``. Distances to the ego that trigger
behaviour (activation ``d_act``, ``d_trig``) are longitudinal: pedestrian x minus ego-centre x.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive.world.params import (
    DECEPTIVE,
    HESITANT,
    NONE,
    RANDOM,
    SUDDEN_APPEARANCE,
    SUDDEN_STOP,
    TURNING_BACK,
    EnvParams,
)


class PedState(NamedTuple):
    """True pedestrian state and its sampled latent parameters theta_p (all scalars)."""

    exists: jax.Array  # bool, z_p
    mode: jax.Array  # int, 0..4 (meaningless when not exists)
    x_m: jax.Array  # fixed longitudinal position
    y_m: jax.Array
    vy_mps: jax.Array
    ay_mps2: jax.Array
    y0_m: jax.Array  # start (the kerb-side refuge it returns to when turning back)
    v_max_mps: jax.Array
    a_max_mps2: jax.Array
    d_act_m: jax.Array
    v_target_mps: jax.Array  # target walking / running speed of the mode
    t_hesitate_s: jax.Array  # hesitant
    t_move_s: jax.Array  # hesitant
    v_slow_mps: jax.Array  # deceptive
    d_trig_m: jax.Array  # deceptive (accelerate) / turning back (retreat)
    y_turn_m: jax.Array  # turning back: absolute y of the turning point
    y_stop_m: jax.Array  # sudden stop: absolute y of the stop line
    active: jax.Array  # bool, ego came within d_act
    triggered: jax.Array  # bool, deceptive accelerating / turning back retreating
    hesitating: jax.Array  # bool, hesitant: in a hesitation phase
    reversing: jax.Array  # bool, hesitant: this hesitation is a slight reverse
    phase_time_s: jax.Array  # hesitant: time spent in the current phase


def eye_xy(ego_xy, params: EnvParams):
    """Driver's eye position [m] from the ego centre. Shape (..., 2)."""
    return ego_xy + jnp.stack([jnp.asarray(params.eye_offset_x_m, float), jnp.asarray(params.eye_offset_y_m, float)])


def _hidden_start(key, params: EnvParams):
    """Start position ~ N(mean, std^2 I), clipped into the truck's shadow as seen from the ego's start.

    y is clipped to the truck's lateral extent, x to [truck's far end, the shadow's far boundary at
    that y] (the boundary is the ray from the eye over the truck's far kerb-side corner), each with a
    small margin, so the start is strictly hidden and never inside the truck.
    """
    p = params
    noise = jax.random.normal(key, (2,)) * p.ped_start_std_m
    x = p.ped_start_x_mean_m + noise[0]
    y = p.ped_start_y_mean_m + noise[1]
    occ_x_hi = p.occ_cx_m + 0.5 * p.occ_length_m
    occ_y_lo = p.occ_cy_m - 0.5 * p.occ_width_m
    occ_y_hi = p.occ_cy_m + 0.5 * p.occ_width_m
    y = jnp.clip(y, occ_y_lo + p.ped_start_margin_m, occ_y_hi - p.ped_start_margin_m)
    eye = eye_xy(jnp.array([p.ego_x0_m, p.ego_y0_m]), p)
    # the ray from the eye over the corner (occ_x_hi, occ_y_hi) reaches lateral y at this x
    x_shadow = eye[0] + (occ_x_hi - eye[0]) * (eye[1] - y) / jnp.maximum(eye[1] - occ_y_hi, 1e-6)
    x = jnp.clip(x, occ_x_hi + p.ped_start_margin_m, x_shadow - p.ped_start_margin_m)
    return x, y


def sample(key, params: EnvParams) -> PedState:
    """Draw a pedestrian (mode, start, theta_p) as appendix B specifies. Works under jit and vmap."""
    p = params
    k_mode, k_start, k_v, k_a, k_dact, k_walk, k_th, k_tm, k_slow, k_trig, k_turn, k_stop = jax.random.split(key, 12)
    u = lambda k, lo, hi: jax.random.uniform(k, (), minval=lo, maxval=hi)
    mode_in = jnp.asarray(p.mode)
    mode = jnp.where(mode_in == RANDOM, jax.random.randint(k_mode, (), 0, 5), mode_in)
    exists = mode != NONE
    mode = jnp.where(exists, mode, 0)
    x, y = _hidden_start(k_start, p)
    v_max = u(k_v, p.ped_v_max_lo_mps, p.ped_v_max_hi_mps)
    a_max = u(k_a, p.ped_a_max_lo_mps2, p.ped_a_max_hi_mps2)
    d_lo = jnp.array([p.hes_d_act_lo_m, p.dec_d_act_lo_m, p.tb_d_act_lo_m, p.ss_d_act_lo_m, p.sa_d_act_lo_m])
    d_hi = jnp.array([p.hes_d_act_hi_m, p.dec_d_act_hi_m, p.tb_d_act_hi_m, p.ss_d_act_hi_m, p.sa_d_act_hi_m])
    d_act = u(k_dact, d_lo[mode], d_hi[mode])
    walk = jnp.minimum(u(k_walk, p.ped_walk_speed_lo_mps, p.ped_walk_speed_hi_mps), v_max)
    v_slow = jnp.minimum(u(k_slow, p.dec_v_slow_lo_mps, p.dec_v_slow_hi_mps), v_max)
    # target speed: walking for the modes that stroll in, v_slow then v_max for deceptive, v_max for sudden
    v_target = jnp.select([mode == DECEPTIVE, mode == SUDDEN_APPEARANCE], [v_slow, v_max], walk)
    trig_lo = jnp.where(mode == TURNING_BACK, p.tb_d_trig_lo_m, p.dec_d_trig_lo_m)
    trig_hi = jnp.where(mode == TURNING_BACK, p.tb_d_trig_hi_m, p.dec_d_trig_hi_m)
    f = lambda v: jnp.asarray(v, jnp.float32)
    return PedState(
        exists=exists,
        mode=mode.astype(jnp.int32),
        x_m=f(x),
        y_m=f(y),
        vy_mps=f(0.0),
        ay_mps2=f(0.0),
        y0_m=f(y),
        v_max_mps=f(v_max),
        a_max_mps2=f(a_max),
        d_act_m=f(d_act),
        v_target_mps=f(v_target),
        t_hesitate_s=f(u(k_th, p.hes_t_hesitate_lo_s, p.hes_t_hesitate_hi_s)),
        t_move_s=f(u(k_tm, p.hes_t_move_lo_s, p.hes_t_move_hi_s)),
        v_slow_mps=f(v_slow),
        d_trig_m=f(u(k_trig, trig_lo, trig_hi)),
        y_turn_m=f(p.road_right_edge_y_m + u(k_turn, p.tb_turn_lo_m, p.tb_turn_hi_m)),
        y_stop_m=f(p.road_right_edge_y_m + u(k_stop, p.ss_stop_lo_m, p.ss_stop_hi_m)),
        active=jnp.array(False),
        triggered=jnp.array(False),
        hesitating=jnp.array(False),
        reversing=jnp.array(False),
        phase_time_s=f(0.0),
    )


def _approach(dist_m, speed_mps, a_max_mps2, dt_s):
    """Signed velocity that reaches a line ``dist_m`` away and stops on it: cruise at ``speed_mps``,
    brake at ``a_max`` in time, never overshoot.

    Exact for the discrete dynamics (velocity changes by at most a_max dt a step, position moves v dt):
    the largest v from which steps at v, v - a dt, v - 2 a dt, ... cover no more than |dist_m|. The
    continuous sqrt(2 a d) profile cannot be followed in discrete steps and overshoots by up to ~0.15 m.
    """
    d = jnp.abs(dist_m)
    a_dt = a_max_mps2 * dt_s
    # n = number of full a dt decrements that fit: a dt^2 n (n + 1) / 2 <= d
    n = jnp.floor(0.5 * (jnp.sqrt(1.0 + 8.0 * d / (a_dt * dt_s)) - 1.0))
    v_stop = (d / dt_s + a_dt * n * (n + 1.0) / 2.0) / (n + 1.0)
    return jnp.sign(dist_m) * jnp.minimum(speed_mps, v_stop)


def step(key, ped: PedState, ego_x_m, params: EnvParams) -> PedState:
    """Advance the pedestrian one step, given the ego centre's x at the start of the step."""
    dt = params.dt_s
    lon_gap = ped.x_m - ego_x_m  # longitudinal distance ego centre -> pedestrian
    just_activated = ped.exists & ~ped.active & (lon_gap <= ped.d_act_m)
    active = ped.active | just_activated

    # turning back retreats at the trigger distance or at its turning point; deceptive accelerates at its trigger
    at_turn = ped.y_m >= ped.y_turn_m - 1e-3
    trig_now = active & (lon_gap < ped.d_trig_m)
    trig_now = jnp.where(ped.mode == TURNING_BACK, trig_now | (active & at_turn), trig_now)
    triggered = ped.triggered | (trig_now & ((ped.mode == TURNING_BACK) | (ped.mode == DECEPTIVE)))

    # hesitant: alternate moving (t_move) and hesitating (t_hesitate: stop, or a slight reverse)
    phase_time = jnp.where(active & ~just_activated, ped.phase_time_s + dt, 0.0)
    phase_len = jnp.where(ped.hesitating, ped.t_hesitate_s, ped.t_move_s)
    switch = (ped.mode == HESITANT) & active & (phase_time >= phase_len)
    hesitating = jnp.where(switch, ~ped.hesitating, ped.hesitating)
    reversing = jnp.where(switch, jax.random.bernoulli(key, params.hes_p_reverse), ped.reversing)
    phase_time = jnp.where(switch, 0.0, phase_time)

    a_max = ped.a_max_mps2
    v_hes = jnp.where(hesitating, jnp.where(reversing, -params.hes_reverse_speed_mps, 0.0), ped.v_target_mps)
    v_dec = jnp.where(triggered, ped.v_max_mps, ped.v_slow_mps)
    v_tb = jnp.where(
        triggered,
        _approach(ped.y0_m - ped.y_m, ped.v_target_mps, a_max, dt),
        _approach(ped.y_turn_m - ped.y_m, ped.v_target_mps, a_max, dt),
    )
    v_ss = _approach(ped.y_stop_m - ped.y_m, ped.v_target_mps, a_max, dt)
    v_sa = ped.v_max_mps
    v_des = jnp.stack([v_hes, v_dec, v_tb, v_ss, v_sa])[ped.mode]
    v_des = jnp.where(active, v_des, 0.0)

    # sudden appearance bursts out: at activation its speed jumps to a share of v_max
    vy = jnp.where(
        just_activated & (ped.mode == SUDDEN_APPEARANCE), params.sa_initial_speed_frac * ped.v_max_mps, ped.vy_mps
    )
    ay = jnp.clip((v_des - vy) / dt, -a_max, a_max)
    vy_new = jnp.clip(vy + ay * dt, -ped.v_max_mps, ped.v_max_mps)
    ay = jnp.where(just_activated & (ped.mode == SUDDEN_APPEARANCE), (vy_new - ped.vy_mps) / dt, (vy_new - vy) / dt)
    y_new = ped.y_m + vy_new * dt
    moved = ped.exists
    return ped._replace(
        y_m=jnp.where(moved, y_new, ped.y_m),
        vy_mps=jnp.where(moved, vy_new, ped.vy_mps),
        ay_mps2=jnp.where(moved, ay, 0.0),
        active=active,
        triggered=triggered,
        hesitating=hesitating,
        reversing=reversing,
        phase_time_s=phase_time,
    )
