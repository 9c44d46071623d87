"""Geometry of the world against brute force: visibility f_v, footprint distance, time-to-collision."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from aifdrive.world import geometry

OCC_C, OCC_S = np.array([5.0, -4.0]), np.array([10.0, 4.0])
LO, HI = OCC_C - OCC_S / 2, OCC_C + OCC_S / 2

_visible = jax.jit(jax.vmap(geometry.is_visible, in_axes=(0, 0, None, None)))
_hits = jax.jit(geometry.segment_hits_box)


def _np_box_distance(pts):
    """Distance (...,) from points (..., 2) to the truck, in float64."""
    gap = np.maximum(np.maximum(LO - pts, pts - HI), 0.0)
    return np.sqrt((gap**2).sum(-1))


def test_visibility_matches_brute_force_sampling_of_the_segment():
    rng = np.random.default_rng(0)
    n, k = 4000, 401
    # eyes and targets around the truck, some inside it
    eye = rng.uniform([-30, -9], [45, 7], (n, 2))
    pt = rng.uniform([-5, -9], [30, 7], (n, 2))
    s = np.linspace(0.0, 1.0, k)
    samples = eye[:, None] + s[None, :, None] * (pt - eye)[:, None]  # (n, k, 2)
    dist = _np_box_distance(samples)  # (n, k)
    hidden_certain = (dist == 0.0).any(1)  # a sample lies in the truck: the segment touches it
    # the distance is 1-Lipschitz along the segment, so every point of it is within h/2 of a sample
    h = np.linalg.norm(pt - eye, axis=1) / (k - 1)
    visible_certain = dist.min(1) > h / 2 + 1e-9
    vis = np.asarray(_visible(jnp.asarray(eye, jnp.float32), jnp.asarray(pt, jnp.float32), OCC_C, OCC_S))
    assert hidden_certain.sum() > 500 and visible_certain.sum() > 500
    assert not vis[hidden_certain].any()
    assert vis[visible_certain].all()
    assert (hidden_certain | visible_certain).mean() > 0.98  # few grazing cases left undecided


@settings(max_examples=150, deadline=None, database=None)  # no .hypothesis/ folder in the tree
# no subnormals: XLA on the CPU flushes them to zero, NumPy does not, and a point at -1e-45 is then both in and out
@given(st.lists(st.floats(-20, 30, allow_nan=False, allow_subnormal=False, width=32), min_size=4, max_size=4))
def test_segment_test_is_symmetric_and_a_zero_length_segment_is_a_point(xs):
    p0, p1 = jnp.array(xs[:2]), jnp.array(xs[2:])
    assert bool(_hits(p0, p1, LO, HI)) == bool(_hits(p1, p0, LO, HI))
    inside = bool(np.all((np.array(xs[:2]) >= LO) & (np.array(xs[:2]) <= HI)))
    assert bool(_hits(p0, p0, LO, HI)) == inside


def test_axis_parallel_segments():
    hits = lambda a, b: bool(_hits(jnp.array(a, float), jnp.array(b, float), LO, HI))
    assert hits([-5, -4], [20, -4])  # straight through, horizontal
    assert not hits([-5, -1], [20, -1])  # above the truck
    assert hits([5, 5], [5, -10])  # vertical through
    assert not hits([11, 5], [11, -10])  # beside it
    assert hits([-5, -2], [20, -2])  # grazing the top edge counts as blocked (closed box)


def test_point_box_distance_against_a_dense_grid():
    rng = np.random.default_rng(1)
    pts = rng.uniform([-10, -12], [20, 4], (300, 2))
    gx, gy = np.meshgrid(np.linspace(LO[0], HI[0], 201), np.linspace(LO[1], HI[1], 81))
    grid = np.stack([gx.ravel(), gy.ravel()], 1)
    brute = np.sqrt(((pts[:, None] - grid[None]) ** 2).sum(-1)).min(1)
    got = np.asarray(geometry.point_box_distance(jnp.asarray(pts), OCC_C, OCC_S))
    spacing = np.hypot(10 / 200, 4 / 80)
    assert np.all(got <= brute + 1e-5) and np.all(brute - got <= spacing / 2 + 1e-5)


def test_time_to_collision_against_stepping_in_time():
    rng = np.random.default_rng(2)
    n, horizon, dt = 400, 10.0, 1e-3
    size, r = np.array([4.5, 2.0]), 1.0
    ego = np.zeros((n, 2))
    ego_v = np.stack([rng.uniform(0, 15, n), rng.uniform(-1, 1, n)], 1)
    ped = rng.uniform([-5, -12], [60, 12], (n, 2))
    ped_v = np.stack([np.zeros(n), rng.uniform(-8, 8, n)], 1)
    got = np.asarray(geometry.time_to_collision(ego, ego_v, size, ped, ped_v, r, horizon))
    t = np.arange(0, horizon + dt / 2, dt)
    rel = (ped - ego)[:, None] + t[None, :, None] * (ped_v - ego_v)[:, None]  # (n, T, 2)
    inside = np.all(np.abs(rel) <= size / 2 + r, axis=-1)
    first = np.where(inside.any(1), t[np.argmax(inside, 1)], horizon)
    assert 30 < (first < horizon).sum() < n  # both cases are exercised
    np.testing.assert_allclose(got, first, atol=2 * dt)


def test_shadow_slopes_agree_with_the_segment_test_for_eyes_above_the_truck():
    # the planner's two-compare visibility test, against the general one, on points everywhere
    # (inside, beside, below and above the truck) and eyes anywhere above its top face
    rng = np.random.default_rng(1)
    pts = rng.uniform([-20, -9], [40, 7], (50_000, 2)).astype(np.float32)
    eyes = rng.uniform([-30, HI[1] + 0.05], [50, 6], (50_000, 2)).astype(np.float32)
    k_min, k_max = geometry.shadow_slopes(jnp.asarray(pts), jnp.asarray(LO), jnp.asarray(HI))
    fast = np.asarray(geometry.hidden_by_slopes(jnp.asarray(eyes), jnp.asarray(pts), k_min, k_max))
    ref = ~np.asarray(_visible(eyes, pts, OCC_C, OCC_S))
    assert 0.05 < ref.mean() < 0.5  # both outcomes are well represented
    np.testing.assert_array_equal(fast, ref)
