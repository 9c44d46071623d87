"""Observation-aware planning (not in the paper): the contingency term of the EFE.

What the ego saves by reacting to a hypothesis once a sighting tells it apart, instead of driving the
candidate to its end whatever it sees (``contingent_terms``). The reaction is the strongest brake, lateral
motion held, at the exact braked positions (``braked_position``).

Shapes: M candidates, N particles, T horizon steps, S_c collision steps.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive.agents import collision
from aifdrive.agents.features import PedFeatures, strided_steps
from aifdrive.agents.preferences import Preferences, collision_log_probs, gauss_nll
from aifdrive.world import geometry, pedestrian
from aifdrive.world.params import EnvParams


def _block_discounts(horizon: int, stride: int, discount):
    """D_s = sum of gamma^k over the steps k of block s, (S_c,): a block's value stands for each of its steps."""
    disc = discount ** jnp.arange(horizon, dtype=jnp.float32)
    return jnp.stack([disc[s : s + stride].sum() for s in range(0, horizon, stride)])


def reaction_comfort(ego_v_mps, starts: np.ndarray, prefs: Preferences, env: EnvParams):
    """Discounted comfort cost (M, B) of the reaction (the strongest brake until the ego stands) starting at
    each step of ``starts`` (B,) (1 <= t_b <= T - 1), from the plan's speed there. ego_v (M, T, 2)."""
    decel = -env.ego_accel_lon_min_mps2
    n_brake = jnp.ceil(ego_v_mps[:, starts - 1, 0] / jnp.maximum(decel * env.dt_s, 1e-6))
    disc = prefs.discount ** jnp.asarray(starts, jnp.float32)
    gamma = prefs.discount
    geometric = jnp.where(gamma < 1.0, (1.0 - gamma**n_brake) / jnp.maximum(1.0 - gamma, 1e-6), n_brake)
    return gauss_nll(decel, 0.0, prefs.accel_lon_std_mps2) * disc * geometric


def braked_position(x0_m, y0_m, vx0_mps, vy0_mps, n_steps, env: EnvParams):
    """Ego position after ``n_steps`` (>= 0) steps of the strongest brake with no lateral acceleration, from
    (x0, y0) at (vx0, vy0): the world's semi-implicit Euler (``scenario.ego_step``) in closed form. Step i
    moves vx_i = max(vx0 - a dt i, 0) along the road and min(|vy0|, vx_i tan(heading max)) across (the lateral
    speed held until the heading limit takes it down with the speed; with ``ego_point_mass`` held for all
    n_steps; the footprint stops at a road edge). Shapes broadcast."""
    dt, decel = env.dt_s, -env.ego_accel_lon_min_mps2
    dv = jnp.maximum(decel * dt, 1e-6)  # speed lost per braking step
    j = jnp.clip(n_steps, 0.0, jnp.floor(vx0_mps / dv))
    lon = lambda q: q * vx0_mps - decel * dt * 0.5 * q * (q + 1.0)  # sum of vx_i over i = 1..q
    speed_y = jnp.abs(vy0_mps)
    if env.ego_point_mass:
        lat = jnp.maximum(n_steps, 0.0) * speed_y
    else:
        tan_h = jnp.tan(env.ego_heading_max_rad)
        held = jnp.clip(jnp.floor((vx0_mps - speed_y / jnp.maximum(tan_h, 1e-9)) / dv), 0.0, j)  # steps still at |vy0|
        lat = held * speed_y + tan_h * (lon(j) - lon(held))
    half_w = 0.5 * env.ego_width_m
    y = jnp.clip(y0_m + jnp.sign(vy0_mps) * dt * lat, env.road_right_edge_y_m + half_w, env.road_left_edge_y_m - half_w)
    return x0_m + dt * lon(j), y


class Reaction(NamedTuple):
    """Per (candidate, particle) (M, N): the state the reaction to a sighting starts from (before its first
    action), its first step (``t_react``; T: none) and its comfort cost."""

    t_react: jax.Array  # int32
    x0_m: jax.Array
    y0_m: jax.Array
    vx0_mps: jax.Array
    vy0_mps: jax.Array
    cost: jax.Array


class Schedule(NamedTuple):
    """Where the collision steps fall and when a reaction to a sighting at each could start."""

    steps: np.ndarray  # (S_c,) the collision steps
    n_reveal: int  # sightings whose reaction starts within the horizon
    react_starts: np.ndarray  # (max(n_reveal, 1),) the reaction's first action for a sighting at each
    comfort: jax.Array  # (M, max(n_reveal, 1)) its discounted comfort cost (``reaction_comfort``)
    discounts: jax.Array  # (S_c,) each block's discount sum (``_block_discounts``)


class FirstStep(NamedTuple):
    """The first step's ego positions (M, 2) and speeds along the road (M,), the particles' positions there
    (2, N) and whether each stands (N,) (or None)."""

    ego_xy_m: jax.Array
    ego_vx_mps: jax.Array
    ped_xy_m: jax.Array
    standing: jax.Array | None


def schedule(ego_v_mps, prefs: Preferences, env: EnvParams) -> Schedule:
    """The ``Schedule`` of a horizon of plans with speeds ego_v_mps (M, T, 2)."""
    horizon, stride = ego_v_mps.shape[1], prefs.ped_term_stride
    steps = strided_steps(horizon, stride)
    starts = steps + prefs.reaction_delay_steps
    n_b = int(np.sum(starts <= horizon - 1))
    react_starts = np.maximum(starts[: max(n_b, 1)], 1)
    comfort = reaction_comfort(ego_v_mps, react_starts, prefs, env)
    return Schedule(steps, n_b, react_starts, comfort, _block_discounts(horizon, stride, prefs.discount))


def _start_reactions(r: Reaction, new, start: int, ego_xy_m, ego_v_mps, cost) -> Reaction:
    """``r`` with a reaction at action ``start`` wherever ``new`` (M, N): it starts from the plan's state before
    that action (ego (M, T, 2)) at comfort cost ``cost`` (M,)."""
    i = start - 1
    return Reaction(
        jnp.where(new, start, r.t_react),
        jnp.where(new, ego_xy_m[:, i, 0][:, None], r.x0_m),
        jnp.where(new, ego_xy_m[:, i, 1][:, None], r.y0_m),
        jnp.where(new, ego_v_mps[:, i, 0][:, None], r.vx0_mps),
        jnp.where(new, ego_v_mps[:, i, 1][:, None], r.vy0_mps),
        jnp.where(new, cost[:, None], r.cost),
    )


def oc_model(standing, prefs: Preferences, env: EnvParams):
    """oc_at(ego_xy, ped_xy, s, speed_mps): the soft o_c at collision step s of (x, y) pairs that broadcast,
    the margin at the ego's speed, as (absorbing o_c, o_c priced at this step only, or None). With
    ``ahead_absorbing`` off, the ahead margin (towards ``standing`` (S_c, N) particles) is the second, the
    speed's the first; with ``standing`` None the full margin alone."""

    def oc_at(ego_xy_m, ped_xy_m, s, speed_mps):
        if standing is None:
            return collision.soft_collision_pairs(ego_xy_m, ped_xy_m, prefs, env), None
        margin = collision.speed_margin(speed_mps, prefs)
        if not prefs.ahead_absorbing:
            return collision.soft_collision_split(ego_xy_m, ped_xy_m, prefs, env, margin, standing[s][None])
        return collision.soft_collision_pairs(ego_xy_m, ped_xy_m, prefs, env, margin, standing[s][None]), None

    return oc_at


def contingent_terms(ego_xy_m, ego_v_mps, peds: PedFeatures, prefs: Preferences, env: EnvParams,
                     vis_blocks: Sequence[int] = ()):  # fmt: skip
    """Observation-aware collision risk, one (M, N) slab per collision step s (in cache at any size). ego (M, T, 2).

    For every (candidate m, particle n), the first collision step k_s at which the ego on m would see the
    particle tell its hypothesis apart (``peds.revealable`` and in view from m's eye) starts a reaction at
    action k_s + ``reaction_delay_steps``: the strongest brake, lateral motion held (``braked_position``).
    Sightings are tested at the collision steps only, so one may count up to stride - 1 steps late (the safe
    side). The ego then takes whichever is cheaper for that particle: going on with the plan, or the reaction
    (its collision risk plus its comfort cost; the progress it loses is not charged, as the nominal plan keeps
    the pragmatic terms). The choice is made per particle, knowing which would collide: an optimistic (lower)
    bound where particles that look alike at the sighting part later. A particle never told apart is scored on
    the plan (open loop). With ``margin_speed_mps`` the soft margin of both branches shrinks with the ego's
    speed there (the reaction's: the speed it brakes from), except towards a standing particle ahead
    (``ahead_margin_m``). The first block's o_c is also taken at the first step (``_with_first_step``).

    Returns the open-loop P(o_c) (S_c, M) (as ``collision.collided_by_step``), the contingency (M,): sum_n w_n
    of min(0, cost of reacting - cost of going on) in nats (<= 0: what being able to react saves), and the
    visibility sum_n w_n f_v (len(vis_blocks), M) at the collision steps ``vis_blocks`` (for the epistemic
    term, which shares the test)."""
    (m, horizon), w = ego_xy_m.shape[:2], peds.weight
    sched = schedule(ego_v_mps, prefs, env)
    ego = ego_xy_m[:, sched.steps]  # (M, S, 2)
    eye = pedestrian.eye_xy(ego, env)
    zeros = jnp.zeros((m, w.shape[0]))
    reaction = Reaction(jnp.full((m, w.shape[0]), horizon, jnp.int32), zeros, zeros, zeros, zeros, zeros)
    standing = peds.standing if prefs.margin_speed_mps > 0 else None
    oc_at = oc_model(standing, prefs, env)
    p_nom, p_vis = [], {}
    for s, k in enumerate(sched.steps):
        ped = (peds.coll_x_m[s][None], peds.coll_y_m[s][None])
        seen = ~geometry.hidden_by_slopes(eye[:, s, None], jnp.stack(ped, -1), peds.coll_k_min[s], peds.coll_k_max[s])
        if s in vis_blocks:
            p_vis[s] = jnp.where(seen, w, 0.0).sum(-1)
        if s < sched.n_reveal:  # a reveal here starts a reaction at react_starts[s]
            new = seen & peds.revealable[s][None] & (reaction.t_react == horizon)
            reaction = _start_reactions(reaction, new, sched.react_starts[s], ego_xy_m, ego_v_mps, sched.comfort[:, s])
        oc, oc_step = oc_at((ego[:, s, 0][:, None], ego[:, s, 1][:, None]), ped, s, ego_v_mps[:, k, 0][:, None])
        if s == 0:  # the next state too: a runner can cross the bumper within a block
            first = FirstStep(ego_xy_m[:, 0], ego_v_mps[:, 0, 0], peds.first_xy_m, None if standing is None else standing[0])
            oc, oc_step = _with_first_step(oc, oc_step, first, oc_at, prefs, env)
        lag = (k + 1 - reaction.t_react).astype(jnp.float32)  # brake steps taken by step k_s
        braked_xy = braked_position(reaction.x0_m, reaction.y0_m, reaction.vx0_mps, reaction.vy0_mps, lag, env)
        braked, braked_step = oc_at(braked_xy, ped, s, reaction.vx0_mps)
        oc_br = jnp.where(lag >= 1, braked, oc)
        cm_nom = oc if s == 0 else jnp.maximum(cm_nom, oc)
        cm_br = oc_br if s == 0 else jnp.maximum(cm_br, oc_br)
        now_nom, now_br = cm_nom, cm_br
        if oc_step is not None:  # this step's P(o_c): the collided-by-now o_c or the stand-off here, the larger
            now_nom = jnp.maximum(cm_nom, oc_step)
            now_br = jnp.maximum(cm_br, jnp.where(lag >= 1, braked_step, oc_step))
        p_nom.append(now_nom @ w)
        gap = sched.discounts[s] * (now_br - now_nom)
        extra = gap if s == 0 else extra + gap
    log_p1, log_p0 = collision_log_probs(prefs)
    saving = jnp.minimum((log_p0 - log_p1) * extra + reaction.cost, 0.0)  # (M, N): 0 where going on is cheaper
    return jnp.stack(p_nom), saving @ w, jnp.stack([p_vis[s] for s in vis_blocks]) if vis_blocks else None


def _with_first_step(oc, oc_step, first: FirstStep, oc_at, prefs: Preferences, env: EnvParams):
    """The first block's (oc, oc_step) (M, N), each the larger of its own and the first step's (``FirstStep``).

    Skipped (lax.cond) when no particle comes within reach of the box round every candidate's footprint: there
    the first step's o_c is 0 and the max changes nothing, so the result is the same and the (M, N) slab is
    spared in almost every step (on one core, +4 ms a step at M = 400, N = 500 where it runs)."""
    ego_xy_m = first.ego_xy_m
    px, py = first.ped_xy_m
    # the footprint at the candidate position nearest each particle, per axis, is the box's nearest point
    near_x = jnp.clip(px, ego_xy_m[:, 0].min(), ego_xy_m[:, 0].max())
    near_y = jnp.clip(py, ego_xy_m[:, 1].min(), ego_xy_m[:, 1].max())
    _, _, gap_m = collision.footprint_gaps((near_x, near_y), (px, py), env)
    # o_c > 0 needs a gap under collision_dist + margin (the margin at most safety_margin); towards a standing
    # particle, the ahead margin's under collision_dist + ahead_margin (the stand-off's: dx under that, dy under
    # collision_dist)
    near = gap_m < env.collision_dist_m + prefs.safety_margin_m
    if first.standing is not None:
        near = near | ((first.standing > 0) & (gap_m < 2.0 * env.collision_dist_m + prefs.ahead_margin_m))
    near = jnp.any(near)

    def check(oc, oc_step):
        oc1, oc1_step = oc_at((ego_xy_m[:, 0][:, None], ego_xy_m[:, 1][:, None]), (px[None], py[None]), 0,
                              first.ego_vx_mps[:, None])
        return jnp.maximum(oc, oc1), None if oc_step is None else jnp.maximum(oc_step, oc1_step)

    return jax.lax.cond(near, check, lambda oc, oc_step: (oc, oc_step), oc, oc_step)
