"""B_0, the prior belief (paper 3.4): z ~ Bernoulli(b0), each particle hidden somewhere behind the truck's far
end (its anchor s_p0, uniform over ``hiding_region`` and hidden from the ego), standing, at equal weights.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from aifdrive.agents.belief import Belief, BeliefParams, anchor_cov, speed_from_uniform
from aifdrive.world import scenario
from aifdrive.world.params import EnvParams


def hiding_region(env_params: EnvParams, bparams: BeliefParams):
    """(lo (2,), hi (2,)) of the prior's box: behind the truck's far end, over its lateral extent."""
    c, s = scenario.occluder(env_params)
    lo = jnp.stack([c[0] + 0.5 * s[0], c[1] - 0.5 * s[1]])
    hi = jnp.stack([c[0] + 0.5 * s[0] + bparams.hide_depth_m, c[1] + 0.5 * s[1]])
    return lo, hi


def fallback_hiding_place(env_params: EnvParams):
    """(2,) a point just behind the middle of the truck's far face: hidden from anywhere before it."""
    c, s = scenario.occluder(env_params)
    return jnp.stack([c[0] + 0.5 * s[0] + 0.05, c[1]])


def sample_anchors(key, n: int, ego_xy_m, env_params: EnvParams, bparams: BeliefParams):
    """n hiding places (n, 2): uniform over ``hiding_region`` restricted to points hidden from ``ego_xy_m``.

    Rejection with ``prior_candidates`` candidates per particle (the first hidden one is kept); a
    particle whose candidates are all visible takes ``fallback_hiding_place``.
    """
    return _anchors_from_uniform(jax.random.uniform(key, (n, bparams.prior_candidates, 2)), ego_xy_m, env_params, bparams)


def _anchors_from_uniform(u, ego_xy_m, env_params: EnvParams, bparams: BeliefParams):
    """``sample_anchors`` given its U(0, 1) draws u (n, C, 2)."""
    lo, hi = hiding_region(env_params, bparams)
    cand = lo + u * (hi - lo)
    hidden = ~scenario.visible(ego_xy_m, cand, env_params)  # (n, C)
    first = jnp.argmax(hidden, axis=1)
    pick = jnp.take_along_axis(cand, first[:, None, None], axis=1)[:, 0]
    return jnp.where(jnp.any(hidden, axis=1)[:, None], pick, fallback_hiding_place(env_params))


def init(key, env_params: EnvParams, bparams: BeliefParams, ego_xy_m=None) -> Belief:
    """B_0: z ~ Bernoulli(b0), drawn systematically (exactly floor or ceil of b0 N particles have z=1,
    E = b0 N; the anchors are i.i.d., so which indices carry z=1 does not matter), anchors from the
    prior (hidden from ``ego_xy_m``, default the ego's start), mean = anchor, equal weights."""
    n, c = bparams.n_particles, bparams.prior_candidates
    u = jax.random.uniform(key, (n * (2 * c + 1) + 1,))  # one draw: random draws dominate CPU compile time
    if ego_xy_m is None:
        ego_xy_m = jnp.array([env_params.ego_x0_m, env_params.ego_y0_m], jnp.float32)
    z = ((jnp.arange(n) + u[-1]) / n < bparams.b0).astype(jnp.float32)
    xy = _anchors_from_uniform(u[n : n * (2 * c + 1)].reshape(n, c, 2), ego_xy_m, env_params, bparams)
    anchor = jnp.concatenate([xy, jnp.zeros((n, 2))], axis=1).astype(jnp.float32)
    return Belief(
        log_w=jnp.full((n,), -math.log(n), jnp.float32),
        z=z,
        mean=anchor,
        cov=jnp.broadcast_to(anchor_cov(bparams), (n, 4, 4)),
        anchor=anchor,
        crossing=jnp.zeros((n,), bool),
        cross_speed_mps=speed_from_uniform(u[:n], bparams),
    )

