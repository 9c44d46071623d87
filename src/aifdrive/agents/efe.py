"""Expected free energy of candidate ego policies (paper eq. for G_k, appendix A).

Per step k of a candidate m:

    G_k = -E_w[log P_d(o_e, o_c)] - H[visibility]

The preference distribution P_d factorises into named terms (``preferences``: the terms, their signs and
switches, and those of the ego alone); the collision term prices the soft o_c of ``collision`` against the
pedestrian features of ``features``. The epistemic term is the entropy of the predicted visibility o_p, a
Bernoulli with p = sum_n w_n z_n f_v(ego_k, s_p,k^(n)). G = sum_k gamma^k G_k.

Observation-aware planning (``observation_aware``, not in the paper) adds ``contingency`` (<= 0): what the
ego saves by reacting to a hypothesis once a sighting tells it apart, instead of driving the candidate to
its end whatever it sees (``contingency.contingent_terms``).

Shapes: M candidates, N particles, T horizon steps.
"""

from __future__ import annotations

import functools
import operator

import jax.numpy as jnp

from aifdrive.agents import collision, contingency
from aifdrive.agents.features import PedFeatures, blocks_to_steps, strided_steps
from aifdrive.agents.preferences import SWITCHES, TERMS, Preferences, collision_log_probs, ego_terms
from aifdrive.world import geometry, pedestrian
from aifdrive.world.params import EnvParams


def check_eye_above_occluder(env: EnvParams) -> None:
    """The planner's visibility test assumes every eye position the ego can reach lies above the truck's
    top face (the truck is parked beside the road); refuse parameters that break it."""
    lowest_eye_y = env.road_right_edge_y_m + 0.5 * env.ego_width_m + env.eye_offset_y_m
    top_y = env.occ_cy_m + 0.5 * env.occ_width_m
    if not lowest_eye_y > top_y:
        raise ValueError(
            f"the driver's eye must stay above the truck: road_right_edge_y_m + ego_width_m / 2 + eye_offset_y_m "
            f"({lowest_eye_y:g}) must exceed occ_cy_m + occ_width_m / 2 ({top_y:g})"
        )


def visibility(ego_xy_m, peds: PedFeatures, env: EnvParams):
    """f_v for every (step, candidate, particle) at the visibility steps. ego (S_v, M, 2) -> bool (S_v, M, N)."""
    eye = pedestrian.eye_xy(ego_xy_m, env)[:, :, None]
    return ~geometry.hidden_by_slopes(eye, peds.vis_xy_m[:, None], peds.vis_k_min[:, None], peds.vis_k_max[:, None])


def pedestrian_probabilities(ego_xy_m, peds: PedFeatures, prefs: Preferences, env: EnvParams):
    """P(o_c) and P(o_p) under the planning belief, (M, T) each: sum_n w_n z_n o_c / f_v, where o_c is
    the particle's soft collision status (absorbing). ego_xy_m (M, T, 2).

    The M x T x N pairs dominate planning time, so they are evaluated every ``ped_term_stride`` (collision)
    and ``epistemic_stride`` (visibility) steps; the last step of each block stands for the block.
    """
    horizon = ego_xy_m.shape[1]
    p_coll = jnp.zeros(ego_xy_m.shape[:2])
    if prefs.use_collision:
        ego = jnp.swapaxes(ego_xy_m[:, strided_steps(horizon, prefs.ped_term_stride)], 0, 1)  # (S_c, M, 2)
        p_coll = blocks_to_steps(collision.collided_by_step(ego, peds, prefs, env), prefs.ped_term_stride, horizon)
    p_vis = visibility_probability(ego_xy_m, peds, prefs, env) if prefs.use_epistemic else jnp.zeros(ego_xy_m.shape[:2])
    return p_coll, p_vis


def visibility_probability(ego_xy_m, peds: PedFeatures, prefs: Preferences, env: EnvParams):
    """P(o_p) = sum_n w_n z_n f_v at the visibility steps, (M, T). ego_xy_m (M, T, 2)."""
    horizon = ego_xy_m.shape[1]
    ego = jnp.swapaxes(ego_xy_m[:, strided_steps(horizon, prefs.epistemic_stride)], 0, 1)
    p_vis = jnp.where(visibility(ego, peds, env), peds.weight, 0.0).sum(-1)
    return blocks_to_steps(p_vis, prefs.epistemic_stride, horizon)


def observation_aware_probabilities(ego_xy_m, ego_v_mps, peds: PedFeatures, prefs: Preferences, env: EnvParams):
    """``pedestrian_probabilities`` and the contingency (``contingency.contingent_terms``): P(o_c), P(o_p) (M, T) and the
    contingency (M,). The visibility at the collision steps serves the epistemic term too wherever its steps
    are among them."""
    horizon = ego_xy_m.shape[1]
    c_steps = list(strided_steps(horizon, prefs.ped_term_stride))
    v_steps = strided_steps(horizon, prefs.epistemic_stride)
    shared = prefs.use_epistemic and all(k in c_steps for k in v_steps)
    vis_blocks = [c_steps.index(k) for k in v_steps] if shared else []
    p_blocks, saving, pv = contingency.contingent_terms(ego_xy_m, ego_v_mps, peds, prefs, env, vis_blocks)
    if shared:
        p_vis = blocks_to_steps(pv, prefs.epistemic_stride, horizon)
    elif prefs.use_epistemic:
        p_vis = visibility_probability(ego_xy_m, peds, prefs, env)
    else:
        p_vis = jnp.zeros(ego_xy_m.shape[:2])
    return blocks_to_steps(p_blocks, prefs.ped_term_stride, horizon), p_vis, saving


def lane_blocked(ego_xy_m, peds: PedFeatures, prefs: Preferences, env: EnvParams):
    """P(a standing particle in the ego lane lies between ``lane_free_behind_m`` behind the footprint's rear and
    ``lane_free_ahead_m`` ahead of its front), (M, T), at the collision steps. ego_xy_m (M, T, 2)."""
    horizon = ego_xy_m.shape[1]
    stride = prefs.ped_term_stride
    in_lane = jnp.abs(peds.coll_y_m - prefs.lane_center_y_m) < 0.5 * env.lane_width_m
    w = peds.weight * peds.standing * in_lane  # (S, N)
    ex = jnp.swapaxes(ego_xy_m[:, strided_steps(horizon, stride), 0], 0, 1)[..., None]  # (S, M, 1)
    rel = peds.coll_x_m[:, None, :] - ex  # (S, M, N)
    half_l = 0.5 * env.ego_length_m
    between = (rel > -half_l - prefs.lane_free_behind_m) & (rel < half_l + prefs.lane_free_ahead_m)
    blocked = jnp.clip(jnp.einsum("smn,sn->sm", between.astype(jnp.float32), w), 0.0, 1.0)
    return blocks_to_steps(blocked, stride, horizon)


def bernoulli_entropy(p):
    """H[Bernoulli(p)] in nats, safe at 0 and 1."""
    p = jnp.clip(p, 1e-7, 1.0 - 1e-7)
    return -(p * jnp.log(p) + (1.0 - p) * jnp.log1p(-p))


def step_terms(ego_xy_m, ego_v_mps, ego_a_mps2, peds: PedFeatures, prefs: Preferences, env: EnvParams) -> dict:
    """Every named term of G_k, as (M, T), before discounting (except ``contingency``, which is its
    discounted sum placed at step 0); switched-off terms are zeros (``contingency`` also with
    ``use_collision`` off).

    ``peds.weight`` (N,) = w_n z_n: the planning weight of a pedestrian hypothesis (absent ones cannot
    collide and cannot be seen). The collision term is -E_w[log P_d(o_c)] with a soft o_c; the epistemic term is
    returned as +H (it enters G with a minus sign).
    """
    terms = ego_terms(ego_xy_m, ego_v_mps, ego_a_mps2, prefs, env)
    if prefs.lane_free_ahead_m > 0:
        terms["lane"] = terms["lane"] * (1.0 - lane_blocked(ego_xy_m, peds, prefs, env))
    if prefs.use_collision and prefs.observation_aware:
        p_coll, p_vis, saving = observation_aware_probabilities(ego_xy_m, ego_v_mps, peds, prefs, env)
        terms["contingency"] = jnp.zeros_like(p_coll).at[:, 0].set(saving)  # its discounted sum, at step 0
    else:
        p_coll, p_vis = pedestrian_probabilities(ego_xy_m, peds, prefs, env)
        terms["contingency"] = jnp.zeros_like(p_coll)
    # -E[log P_d(o_c)] = -(p log P(1) + (1 - p) log P(0))
    log_p1, log_p0 = collision_log_probs(prefs)
    terms["collision"] = -(p_coll * log_p1 + (1.0 - p_coll) * log_p0)
    terms["epistemic"] = prefs.epistemic_weight * bernoulli_entropy(p_vis)
    return {name: terms[name] if getattr(prefs, SWITCHES[name]) else jnp.zeros_like(terms[name]) for name in TERMS}


def expected_free_energy(terms: dict, prefs: Preferences):
    """G (M,) = sum_k gamma^k G_k, and each named term's discounted sum (M,) for explanation."""
    horizon = next(iter(terms.values())).shape[-1]
    disc = prefs.discount ** jnp.arange(horizon, dtype=jnp.float32)
    sums = {k: v @ disc for k, v in terms.items()}
    return signed_sum(sums), sums


def signed_sum(sums: dict):
    """sum of sign * term over ``TERMS``, added left to right in ``TERMS`` order. sums: name -> (M,)."""
    return functools.reduce(operator.add, (sums[name] if sign > 0 else -sums[name] for name, sign in TERMS.items()))
