"""The predicted collision observation o_c of an (ego, pedestrian) pair: a soft surrogate of the world's
collision test, 1 within the collision distance of the ego's footprint and ramping to 0 over a safety
margin, with the margins that shrink at a crawl and widen towards a pedestrian standing ahead; and the
open-loop P(o_c) of candidates against the planning particles (absorbing: "collided by step s").
"""

from __future__ import annotations

import jax.numpy as jnp

from aifdrive.agents.features import PedFeatures
from aifdrive.agents.preferences import Preferences
from aifdrive.world.params import EnvParams


def soft_collision(ego_x_m, ego_y_m, ped_x_m, ped_y_m, prefs: Preferences, env: EnvParams):
    """Predicted o_c in [0, 1] for every (candidate, particle): 1 within the collision distance of the
    footprint, ramping to 0 at ``safety_margin_m`` further out (a smooth surrogate the sampler can climb).
    ego (..., M), ped (..., N) -> (..., M, N)."""
    ego = (ego_x_m[..., None], ego_y_m[..., None])
    return soft_collision_pairs(ego, (ped_x_m[..., None, :], ped_y_m[..., None, :]), prefs, env)


def soft_collision_pairs(ego_xy_m, ped_xy_m, prefs: Preferences, env: EnvParams, margin_m=None, standing=None):
    """``soft_collision`` of ego and pedestrian coordinates, each an (x, y) pair of arrays that broadcast
    against each other.

    ``margin_m`` (broadcasting too) replaces ``prefs.safety_margin_m``; with ``standing`` (broadcasting,
    in [0, 1]) the margin towards a standing pedestrian ahead of (or behind) the footprint blends to
    ``prefs.ahead_margin_m``, fully where the lateral gap is 0 and not at all from ``collision_dist_m`` on:
    room to steer round a pedestrian who stands in the ego's path."""
    margin = prefs.safety_margin_m if margin_m is None else margin_m
    dx, dy, dist = footprint_gaps(ego_xy_m, ped_xy_m, env)
    if standing is not None:
        margin = _ahead_margin(margin, dx, dy, standing, prefs, env)
    return _ramp(dist, margin, env)


def soft_collision_split(ego_xy_m, ped_xy_m, prefs: Preferences, env: EnvParams, margin_m, standing):
    """``soft_collision_pairs`` with the margin ``margin_m`` alone and with the ahead margin of ``standing``
    as well, from one distance: (o_c, o_c with the ahead margin), each broadcast."""
    dx, dy, dist = footprint_gaps(ego_xy_m, ped_xy_m, env)
    oc = _ramp(dist, margin_m, env)
    if prefs.standoff_flat:
        across = jnp.clip((env.collision_dist_m - dy) / prefs.standoff_fade_m, 0.0, 1.0) * standing
        return oc, jnp.maximum(oc, _ramp(dx, prefs.ahead_margin_m, env) * across)
    return oc, _ramp(dist, _ahead_margin(margin_m, dx, dy, standing, prefs, env), env)


def footprint_gaps(ego_xy_m, ped_xy_m, env: EnvParams):
    """(dx, dy, distance) from the ego footprint at (x, y) to the pedestrian point (x, y) [m], broadcast."""
    (ego_x_m, ego_y_m), (ped_x_m, ped_y_m) = ego_xy_m, ped_xy_m
    dx = jnp.maximum(jnp.abs(ped_x_m - ego_x_m) - 0.5 * env.ego_length_m, 0.0)
    dy = jnp.maximum(jnp.abs(ped_y_m - ego_y_m) - 0.5 * env.ego_width_m, 0.0)
    return dx, dy, jnp.sqrt(dx * dx + dy * dy)


def _ahead_margin(margin_m, dx, dy, standing, prefs: Preferences, env: EnvParams):
    """The margin blended to ``prefs.ahead_margin_m`` towards a standing pedestrian ahead (or behind)."""
    ahead = jnp.clip(1.0 - dy / env.collision_dist_m, 0.0, 1.0) * (dx > 0) * standing
    return margin_m + (prefs.ahead_margin_m - margin_m) * ahead


def _ramp(dist_m, margin_m, env: EnvParams):
    """Soft o_c: 1 within the collision distance, 0 from ``margin_m`` further out."""
    return jnp.clip((env.collision_dist_m + margin_m - dist_m) / jnp.maximum(margin_m, 1e-3), 0.0, 1.0)


def speed_margin(speed_mps, prefs: Preferences):
    """The soft margin at an ego speed: ``safety_margin_m`` scaled by speed / ``margin_speed_mps`` up to 1
    (the full margin whenever ``margin_speed_mps`` is 0). Shapes broadcast.

    Why: the margin is the planner's room for what its prediction misses; a car that crawls can stop at
    once, so a crawl past a pedestrian at 1.5 m is not half a collision, as the full ramp prices it."""
    if prefs.margin_speed_mps <= 0:
        return jnp.full(jnp.shape(speed_mps), prefs.safety_margin_m)
    return prefs.safety_margin_m * jnp.clip(speed_mps / prefs.margin_speed_mps, 0.0, 1.0)


def collided_by_step(ego_xy_m, peds: PedFeatures, prefs: Preferences, env: EnvParams):
    """sum_n w_n max_{s' <= s} o_c(s', m, n), (S_c, M) from ego (S_c, M, 2).

    A collision ends the episode: predicted o_c at step s is "collided by step s" (running max over
    steps), so a near pass costs once, however many steps it lasts, and an earlier collision costs more.
    The maxima are unrolled over the few steps. A large (S_c, M, N) block (8 MB at M = 400, N = 500)
    would go through memory three times, so there one (M, N) slab is done at a time, in cache; a small
    block is done whole, which saves the per-slab dispatch (``_BLOCK_FLOATS`` is the crossover)."""
    n_steps, m = ego_xy_m.shape[:2]
    ex, ey, px, py = ego_xy_m[..., 0], ego_xy_m[..., 1], peds.coll_x_m, peds.coll_y_m
    whole = n_steps * m * peds.weight.shape[0] <= _BLOCK_FLOATS
    block = soft_collision(ex, ey, px, py, prefs, env) if whole else None
    collided = []
    for s in range(n_steps):
        oc = block[s] if whole else soft_collision(ex[s], ey[s], px[s], py[s], prefs, env)
        collided.append(oc if s == 0 else jnp.maximum(collided[-1], oc))
    if whole:
        return jnp.stack(collided) @ peds.weight
    return jnp.stack([c @ peds.weight for c in collided])


# Tuning constant: the largest (S_c, M, N) block done whole (3.2 MB of float32), the crossover between
# the two paths as measured on a 2-core x86 CPU with 1 MB of L2 cache per core
_BLOCK_FLOATS = 800_000

