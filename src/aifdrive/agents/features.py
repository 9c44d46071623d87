"""What the pedestrian terms of the EFE need of the planning particles' rollouts, computed once per planning
step and shared by every candidate: their weights, their positions on the collision and visibility grids,
the truck's shadow slopes there, and which rollouts stand.

The M x T x N (candidate, step, particle) pairs dominate planning time, so the collision term is evaluated
every ``ped_term_stride`` steps and the visibility every ``epistemic_stride``; the last step of each block
stands for the block (``strided_steps``, ``blocks_to_steps``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive.agents.preferences import Preferences
from aifdrive.world import geometry
from aifdrive.world.params import EnvParams
from aifdrive.world.scenario import occluder


class PedFeatures(NamedTuple):
    """What the cost needs of the pedestrian hypotheses, computed once per planning step and shared by
    all M x K candidate evaluations. S_c = ceil(T / ped_term_stride), S_v = ceil(T / epistemic_stride).
    Positions are split by coordinate, steps first, so the (step, candidate, particle) pairs run over
    contiguous particle rows."""

    weight: jax.Array  # (N,) w_n z_n
    coll_x_m: jax.Array  # (S_c, N) positions at the collision steps
    coll_y_m: jax.Array
    vis_xy_m: jax.Array  # (S_v, N, 2) positions at the visibility steps
    vis_k_min: jax.Array  # (S_v, N) shadow slopes (geometry.shadow_slopes)
    vis_k_max: jax.Array
    coll_k_min: jax.Array | None = None  # (S_c, N) shadow slopes at the collision steps (observation-aware only)
    coll_k_max: jax.Array | None = None
    revealable: jax.Array | None = None  # (S_c, N) bool: seeing the particle there tells it apart from the expected
    standing: jax.Array | None = None  # (S_c, N) 1 where the rollout stands over a collision block (standing_blocks)
    first_xy_m: jax.Array | None = None  # (2, N) x and y at the first step (observation-aware only)


def strided_steps(horizon: int, stride: int) -> np.ndarray:
    """The last step of each block of ``stride`` steps; the block's value is taken there. (ceil(T/stride),) ints."""
    return np.minimum(np.arange(stride - 1, horizon + stride - 1, stride), horizon - 1)


def pedestrian_features(ped_xy_m, ped_weight, prefs: Preferences, env: EnvParams, seen_now=None,
                        expected=None) -> PedFeatures:  # fmt: skip
    """ped_xy_m (N, T, 2) rollouts of the planning particles, ped_weight (N,) their w_n z_n.

    Observation-aware only: ``seen_now`` (N,) bool, the particle's position is in view now; ``expected`` (N,)
    bool, its rollout is the belief's expectation (not an injected maneuver); both default to all True.
    A hidden particle is told apart the moment it is seen; one in view once its path strays ``reveal_dist_m`` from the weighted mean path of
    the expected particles in view (what the ego expects to observe)."""
    horizon = ped_xy_m.shape[1]
    coll = jnp.swapaxes(ped_xy_m[:, strided_steps(horizon, prefs.ped_term_stride)], 0, 1)
    vis = jnp.swapaxes(ped_xy_m[:, strided_steps(horizon, prefs.epistemic_stride)], 0, 1)
    c, s = occluder(env)
    lo, hi = geometry.box_bounds(c, s)
    k_min, k_max = geometry.shadow_slopes(vis, lo, hi)
    standing = standing_blocks(coll[..., 1], prefs.ped_term_stride, prefs.standing_speed_mps, env)
    if not prefs.observation_aware:
        return PedFeatures(ped_weight, coll[..., 0], coll[..., 1], vis, k_min, k_max, standing=standing)
    ck_min, ck_max = geometry.shadow_slopes(coll, lo, hi)
    n = ped_weight.shape[0]
    seen_now = jnp.ones((n,), bool) if seen_now is None else seen_now
    expected = jnp.ones((n,), bool) if expected is None else expected
    ref_w = ped_weight * seen_now * expected
    ref_y = (coll[..., 1] @ ref_w) / jnp.maximum(ref_w.sum(), 1e-12)  # (S_c,)
    strays = jnp.abs(coll[..., 1] - ref_y[:, None]) > prefs.reveal_dist_m
    revealable = ~seen_now[None] | strays
    return PedFeatures(ped_weight, coll[..., 0], coll[..., 1], vis, k_min, k_max, ck_min, ck_max, revealable, standing,
                       ped_xy_m[:, 0].T)


def blocks_to_steps(x, stride: int, horizon: int):
    """(S, M) values of the blocks of ``stride`` steps -> (M, T): each block's value at each of its steps."""
    return jnp.repeat(x.T, stride, axis=-1)[:, :horizon]


def standing_blocks(coll_y_m, stride: int, speed_mps, env: EnvParams):
    """1 where a particle's rollout moves across at under ``speed_mps`` over a collision block, else 0; the
    first block takes its successor's value. coll_y_m (S_c, N) -> (S_c, N) float."""
    moved = jnp.abs(jnp.diff(coll_y_m, axis=0, prepend=coll_y_m[:1]))
    moved = moved.at[0].set(moved[min(1, coll_y_m.shape[0] - 1)])
    return (moved < speed_mps * stride * env.dt_s).astype(jnp.float32)


