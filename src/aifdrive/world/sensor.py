"""The pedestrian detector: what the observation reports of the true state, with optional sensor faults.

The faults are world parameters (``EnvParams``), all off by default, and they enter only here: the true
state (ego, pedestrian, collision, ``ped_visible``) never depends on them. For one step the report is
built in this order:

1. latency ``obs_latency_steps`` = k: the detection (visible or not, and where) is the one of k steps
   ago, taken from ``DetectionHistory`` (the ego's own state in the observation is current);
2. missed detection ``detect_miss_prob``: a detection is reported as "not visible";
3. measurement noise ``meas_noise_std_m``: Gaussian noise on a reported position;
4. phantom ``phantom_rate_per_step``: on a step with no detection left to report, a false detection at
   a uniform point of the truck's shadow as seen from the ego now (in the truck's lateral band, within
   ``phantom_reach_m`` of its ends, not inside it). One pedestrian slot: a phantom never hides a detection.

Random draws: the noise comes from the observation key itself, as it did before the other faults
existed (a noisy world draws the same noise); the other faults from keys folded out of it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive.world import geometry, pedestrian
from aifdrive.world.params import MAX_OBS_LATENCY_STEPS, EnvParams

PHANTOM_CANDIDATES = 64  # uniform draws per step; the first hidden one is the phantom (exactly uniform on the shadow);
# the shadow is at least a tenth of the band wherever the ego is on the road, so none is hidden < 1e-3 of steps


class DetectionHistory(NamedTuple):
    """The true detection of the last ``MAX_OBS_LATENCY_STEPS + 1`` steps, newest first (index k = k steps old)."""

    seen: jax.Array  # (K + 1,) bool: pedestrian visible
    xy_m: jax.Array  # (K + 1, 2) float32: its true position (0 where not seen)


def initial_history(seen, xy_m) -> DetectionHistory:
    """The history at the episode's start: the initial detection, as if it had held for K steps."""
    n = MAX_OBS_LATENCY_STEPS + 1
    xy = jnp.where(seen, jnp.asarray(xy_m, jnp.float32), 0.0)
    return DetectionHistory(jnp.full((n,), seen), jnp.broadcast_to(xy, (n, 2)))


def push(history: DetectionHistory, seen, xy_m) -> DetectionHistory:
    """The history one step on: ``(seen, xy_m)`` first, the oldest entry dropped."""
    xy = jnp.where(seen, jnp.asarray(xy_m, jnp.float32), 0.0)
    return DetectionHistory(jnp.concatenate([seen[None], history.seen[:-1]]),
                            jnp.concatenate([xy[None], history.xy_m[:-1]]))  # fmt: skip


def phantom_region(params: EnvParams):
    """(lo (2,), hi (2,)) of the box phantoms are drawn in: the truck's lateral band, ``phantom_reach_m``
    beyond each of its ends."""
    half = 0.5 * jnp.array([params.occ_length_m, params.occ_width_m])
    c = jnp.array([params.occ_cx_m, params.occ_cy_m])
    reach = jnp.array([params.phantom_reach_m, 0.0])
    return c - half - reach, c + half + reach


def sample_phantom(key, ego_xy_m, params: EnvParams):
    """A uniform point of the truck's shadow (hidden from the driver's eye at ``ego_xy_m``, inside
    ``phantom_region``, outside the truck) by rejection among ``PHANTOM_CANDIDATES`` draws.
    Returns (found: bool, xy (2,)); ``found`` is False in the rare step where no draw was hidden."""
    lo, hi = phantom_region(params)
    pts = lo + jax.random.uniform(key, (PHANTOM_CANDIDATES, 2)) * (hi - lo)
    c = jnp.array([params.occ_cx_m, params.occ_cy_m])
    size = jnp.array([params.occ_length_m, params.occ_width_m])
    t_lo, t_hi = geometry.box_bounds(c, size)
    in_truck = jnp.all((pts >= t_lo) & (pts <= t_hi), axis=-1)
    hidden = ~geometry.is_visible(pedestrian.eye_xy(ego_xy_m, params), pts, c, size) & ~in_truck
    return jnp.any(hidden), pts[jnp.argmax(hidden)]


def report(key, history: DetectionHistory, ego_xy_m, params: EnvParams):
    """What the detector reports this step: (o_p bool, measured xy (2,) float32, 0 when not seen)."""
    k = jnp.clip(jnp.asarray(params.obs_latency_steps, jnp.int32), 0, MAX_OBS_LATENCY_STEPS)
    seen, xy = history.seen[k], history.xy_m[k]
    seen = seen & ~(jax.random.uniform(jax.random.fold_in(key, 1)) < params.detect_miss_prob)
    noise = jax.random.normal(key, (2,)) * params.meas_noise_std_m
    meas = jnp.where(seen, xy + noise, 0.0)
    found, ghost_xy = sample_phantom(jax.random.fold_in(key, 3), ego_xy_m, params)
    ghost = ~seen & found & (jax.random.uniform(jax.random.fold_in(key, 2)) < params.phantom_rate_per_step)
    return seen | ghost, jnp.where(ghost, ghost_xy, meas).astype(jnp.float32)
