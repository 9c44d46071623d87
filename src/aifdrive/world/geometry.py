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
    """True where the closed segment p0 -> p1 touches the box [lo, hi].

    Separating-axis test, without divisions (it runs M x N x T times per planning step): the segment
    misses the box iff their bounding boxes are disjoint or all four box corners lie strictly on one
    side of the segment's line. Shapes: p0, p1 (..., 2); lo, hi (2,). Returns bool (...,).
    """
    p0_xy, p1_xy = jnp.asarray(p0_xy), jnp.asarray(p1_xy)
    x0, y0, x1, y1 = p0_xy[..., 0], p0_xy[..., 1], p1_xy[..., 0], p1_xy[..., 1]
    bbox = (
        (jnp.minimum(x0, x1) <= hi_xy[0]) & (jnp.maximum(x0, x1) >= lo_xy[0])
        & (jnp.minimum(y0, y1) <= hi_xy[1]) & (jnp.maximum(y0, y1) >= lo_xy[1])
    )  # fmt: skip
    dx, dy = x1 - x0, y1 - y0
    # cross((p1 - p0), (corner - p0)) for the four corners
    ax, bx = lo_xy[0] - x0, hi_xy[0] - x0
    ay, by = lo_xy[1] - y0, hi_xy[1] - y0
    c1, c2, c3, c4 = dx * ay - dy * ax, dx * ay - dy * bx, dx * by - dy * ax, dx * by - dy * bx
    lo_c = jnp.minimum(jnp.minimum(c1, c2), jnp.minimum(c3, c4))
    hi_c = jnp.maximum(jnp.maximum(c1, c2), jnp.maximum(c3, c4))
    return bbox & (lo_c <= 0.0) & (hi_c >= 0.0)


def is_visible(eye_xy, point_xy, occ_center_xy, occ_size_xy):
    """f_v: the line of sight from ``eye_xy`` to ``point_xy`` is not blocked by the occluder.

    A point inside the occluder is hidden. Shapes: eye (..., 2), point (..., 2). Returns bool (...,).
    """
    lo, hi = box_bounds(occ_center_xy, occ_size_xy)
    return ~segment_hits_box(jnp.asarray(eye_xy), jnp.asarray(point_xy), lo, hi)


def shadow_slopes(point_xy, lo_xy, hi_xy):
    """The eye positions from which a point is hidden, for eyes above the box (eye_y > hi_y).

    Seen from the point, the box blocks the upward rays x = px + k (y - py) with k in [k_min, k_max];
    so an eye e above the box is blind to the point iff

        k_min (e_y - p_y) <= e_x - p_x <= k_max (e_y - p_y),

    two multiply-compares per (eye, point) pair instead of a segment-box test: the planner pays this
    M x T x N times per cost evaluation and the slopes only N x T times per planning step. A point at or
    above the box's top face is never hidden (k_min = +inf, k_max = -inf); one beside the box at its
    height is blind to a half-line of eyes (an infinite slope). Shapes: point (..., 2); lo, hi (2,).
    Returns (k_min, k_max), each (...,).
    """
    px, py = point_xy[..., 0], point_xy[..., 1]
    a, b = lo_xy[0] - px, hi_xy[0] - px  # the box's x-extent relative to the point
    d_lo = jnp.maximum(lo_xy[1] - py, 0.0)  # rise to the box's bottom face (0 beside or inside it)
    d_hi = hi_xy[1] - py  # rise to the top face
    below_top = d_hi > 0.0
    d_hi = jnp.where(below_top, d_hi, 1.0)
    # a ray with slope k meets the box iff k * d lies in [a, b] for some rise d in [d_lo, d_hi]
    k_min = jnp.where(a < 0.0, jnp.where(d_lo > 0.0, a / jnp.where(d_lo > 0.0, d_lo, 1.0), -jnp.inf), a / d_hi)
    k_max = jnp.where(b > 0.0, jnp.where(d_lo > 0.0, b / jnp.where(d_lo > 0.0, d_lo, 1.0), jnp.inf), b / d_hi)
    return jnp.where(below_top, k_min, jnp.inf), jnp.where(below_top, k_max, -jnp.inf)


def hidden_by_slopes(eye_xy, point_xy, k_min, k_max):
    """The test of ``shadow_slopes`` (valid for eyes above the box). Broadcasting shapes -> bool."""
    rise = eye_xy[..., 1] - point_xy[..., 1]
    run = eye_xy[..., 0] - point_xy[..., 0]
    return (rise > 0.0) & (run >= k_min * rise) & (run <= k_max * rise)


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
