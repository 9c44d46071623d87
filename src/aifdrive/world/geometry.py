"""Planar geometry of the scenario, pure JAX, axis-aligned boxes only.

A box is given by its centre ``(cx, cy)`` and size ``(length along x, width along y)``.
All functions broadcast over leading batch dimensions of their point arguments.
"""

from __future__ import annotations

import jax.numpy as jnp

_EPS = 1e-9


def box_bounds(center_xy, size_xy):
    """(lo_xy, hi_xy) corners of an axis-aligned box. Shapes (..., 2) -> two (..., 2)."""
    half = 0.5 * jnp.asarray(size_xy)
    center_xy = jnp.asarray(center_xy)
    return center_xy - half, center_xy + half


def segment_hits_box(p0_xy, p1_xy, lo_xy, hi_xy):
    """True where the closed segment p0 -> p1 touches the box [lo, hi] (Liang-Barsky slab test).

    Shapes: p0, p1 (..., 2); lo, hi (2,). Returns bool (...,).
    """
    d = p1_xy - p0_xy
    small = jnp.abs(d) < _EPS
    safe_d = jnp.where(small, 1.0, d)
    t_a = (lo_xy - p0_xy) / safe_d
    t_b = (hi_xy - p0_xy) / safe_d
    t_near = jnp.where(small, -jnp.inf, jnp.minimum(t_a, t_b))
    t_far = jnp.where(small, jnp.inf, jnp.maximum(t_a, t_b))
    # a coordinate that does not change must already lie inside the slab
    inside_slab = (p0_xy >= lo_xy) & (p0_xy <= hi_xy)
    parallel_miss = jnp.any(small & ~inside_slab, axis=-1)
    t_enter = jnp.maximum(jnp.max(t_near, axis=-1), 0.0)
    t_exit = jnp.minimum(jnp.min(t_far, axis=-1), 1.0)
    return (t_enter <= t_exit) & ~parallel_miss


def is_visible(eye_xy, point_xy, occ_center_xy, occ_size_xy):
    """f_v: the line of sight from ``eye_xy`` to ``point_xy`` is not blocked by the occluder.

    A point inside the occluder is hidden. Shapes: eye (..., 2), point (..., 2). Returns bool (...,).
    """
    lo, hi = box_bounds(occ_center_xy, occ_size_xy)
    return ~segment_hits_box(jnp.asarray(eye_xy), jnp.asarray(point_xy), lo, hi)


def point_box_distance(point_xy, center_xy, size_xy):
    """Euclidean distance [m] from a point to an axis-aligned box (0 inside). Shapes (..., 2) -> (...,)."""
    lo, hi = box_bounds(center_xy, size_xy)
    gap = jnp.maximum(jnp.maximum(lo - point_xy, point_xy - hi), 0.0)
    return jnp.sqrt(jnp.sum(gap**2, axis=-1) + 0.0)


def time_to_collision(ego_xy, ego_vel, ego_size_xy, ped_xy, ped_vel, collision_dist_m, horizon_s):
    """Time [s] until the pedestrian, both moving at their current velocities, comes within
    ``collision_dist_m`` of the ego footprint; ``horizon_s`` when it does not within the horizon.

    The footprint inflated by ``collision_dist_m`` is taken as a box (square corners: at most
    0.41 * collision_dist_m conservative at the corners). 0 when already within it.
    Shapes: positions and velocities (..., 2). Returns (...,).
    """
    rel_p = ped_xy - ego_xy
    rel_v = ped_vel - ego_vel
    half = 0.5 * jnp.asarray(ego_size_xy) + collision_dist_m
    small = jnp.abs(rel_v) < _EPS
    safe_v = jnp.where(small, 1.0, rel_v)
    t_a = (-half - rel_p) / safe_v
    t_b = (half - rel_p) / safe_v
    inside_slab = jnp.abs(rel_p) <= half
    t_near = jnp.where(small, jnp.where(inside_slab, -jnp.inf, jnp.inf), jnp.minimum(t_a, t_b))
    t_far = jnp.where(small, jnp.where(inside_slab, jnp.inf, -jnp.inf), jnp.maximum(t_a, t_b))
    t_enter = jnp.maximum(jnp.max(t_near, axis=-1), 0.0)
    t_exit = jnp.min(t_far, axis=-1)
    hits = t_enter <= t_exit
    return jnp.where(hits, jnp.minimum(t_enter, horizon_s), horizon_s)
