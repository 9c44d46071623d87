"""Expected free energy of candidate ego policies (paper eq. for G_k, appendix A).

Per step k of a candidate m:

    G_k = -E_w[log P_d(o_e, o_c)] - H[visibility]

The preference distribution P_d factorises into named terms, each an explicit log-probability
(Gaussian preferences over speed, lane position and acceleration; Bernoulli preferences over leaving
the road and over collision). Constants of the log-densities are dropped (they do not change the
argmin). The epistemic term is the entropy of the predicted visibility o_p, a Bernoulli with
p = sum_n w_n z_n f_v(ego_k, s_p,k^(n)). G = sum_k gamma^k G_k. ``TERMS`` lists the named terms and
their signs in G; every term has a switch (``SWITCHES``), so the paper's ablations (and ours) are one flag.

Observation-aware planning (``observation_aware``, not in the paper) adds ``contingency`` (<= 0): what the
ego saves by reacting to a hypothesis once a sighting tells it apart, instead of driving the candidate to
its end whatever it sees (``contingent_terms``).

Shapes: M candidates, N particles, T horizon steps.
"""

from __future__ import annotations

import functools
import operator
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive import config
from aifdrive.config import ranged
from aifdrive.world import geometry, pedestrian
from aifdrive.world.params import EnvParams
from aifdrive.world.scenario import occluder


@dataclass(frozen=True)
class Preferences:
    """P_d, the agent's preferred observations, as log-probabilities (nats)."""

    desired_speed_mps: float = ranged(10.0, 0.0, 50.0, doc="mean of the Gaussian speed preference")
    speed_std_mps: float = ranged(3.0, 0.0, 50.0, open_lo=True)
    goal_log_prob_per_m: float = ranged(-10.0, -1e4, 0.0,
                                        doc="log P_d per metre the horizon ends behind the desired-speed drive (cost-to-go)")
    lane_center_y_m: float = ranged(0.0, -10.0, 10.0)
    lane_std_m: float = ranged(1.0, 0.0, 10.0, open_lo=True)
    accel_lon_std_mps2: float = ranged(3.0, 0.0, 50.0, open_lo=True, doc="comfort")
    accel_lat_std_mps2: float = ranged(1.5, 0.0, 50.0, open_lo=True, doc="comfort")
    edge_margin_m: float = ranged(0.05, 0.0, 5.0, doc="footprint closer than this to a road edge counts as leaving it")
    edge_log_prob: float = ranged(-10.0, -1e6, 0.0, doc="log P_d(at the road edge)")
    collision_log_prob: float = ranged(-100.0, -1e6, 0.0, doc="log P_d(o_c = 1)")
    safety_margin_m: float = ranged(1.0, 0.0, 10.0, doc="soft collision ramps from 0 at collision_dist+margin to 1 at collision_dist")
    discount: float = ranged(0.97, 0.0, 1.0, open_lo=True, doc="gamma of G = sum_k gamma^k G_k")
    epistemic_weight: float = ranged(1.0, 0.0, 1e3, doc="1 is the paper's unweighted entropy")
    ped_term_stride: int = ranged(4, 1, 100, static=True, doc="evaluate the collision term every this many steps")
    epistemic_stride: int = ranged(8, 1, 100, static=True, doc="evaluate the visibility entropy every this many steps")
    use_progress: bool = ranged(True, static=True)
    use_lane: bool = ranged(True, static=True)
    use_edges: bool = ranged(True, static=True)
    use_comfort: bool = ranged(True, static=True)
    use_collision: bool = ranged(True, static=True)
    use_epistemic: bool = ranged(True, static=True)
    observation_aware: bool = ranged(True, static=True,
                                     doc="score each hypothesis's risk on the ego's reaction once it sees it "
                                         "(contingency EFE); False, with settle_s = 0: the paper's open loop")
    reaction_delay_steps: int = ranged(3, 1, 100, static=True,
                                       doc="the reaction's first action is this many actions after the state in which a hypothesis is seen "
                                           "((d - 1) dt without braking)")
    margin_speed_mps: float = ranged(10.0, 0.0, 50.0, static=True,
                                     doc="observation-aware: below this ego speed the soft margin shrinks in proportion to the "
                                         "speed (the plan's at each step; on the reaction branch, the speed the brake starts from); 0: full margin")
    ahead_margin_m: float = ranged(4.0, 0.0, 20.0, open_lo=True,
                                   doc="with margin_speed_mps: the soft margin towards a pedestrian ahead of the footprint "
                                       "(blending to the speed's margin as the lateral gap grows to collision_dist_m)")
    standing_speed_mps: float = ranged(0.5, 0.0, 20.0,
                                       doc="with margin_speed_mps: a particle whose rollout moves across slower than this "
                                           "over a collision block stands (the ahead margin applies to it); "
                                           "as HypothesisParams.moving_speed_mps")
    ahead_absorbing: bool = ranged(False, static=True,
                                   doc="with margin_speed_mps: True, the ahead margin's o_c absorbs as a collision does; "
                                       "False, it is priced step by step (a stand-off preference), only the speed's "
                                       "margin absorbing")
    lane_free_ahead_m: float = ranged(15.0, 0.0, 100.0, static=True,
                                      doc="the lane term lapses while a standing particle in the ego lane is at most "
                                          "this far ahead of the footprint (and not yet passed); 0: never")
    lane_free_behind_m: float = ranged(2.0, 0.0, 100.0,
                                       doc="with lane_free_ahead_m: how far behind the footprint's rear the pedestrian "
                                           "still counts as not passed")
    standoff_flat: bool = ranged(True, static=True,
                                 doc="with ahead_absorbing off: the stand-off is a ramp on the longitudinal gap alone, "
                                     "flat across the pedestrian's path (fading over standoff_fade_m to the collision "
                                     "distance), so that sliding out of the path in front costs no more than staying")
    standoff_fade_m: float = ranged(0.25, 0.0, 10.0, open_lo=True, doc="with standoff_flat: the lateral fade")
    reveal_dist_m: float = ranged(0.5, 0.0, 10.0,
                                  doc="a pedestrian in view shows a hypothesis once it strays this far "
                                      "from the expected path")

    def __post_init__(self):
        if config.is_concrete(self):
            config.check_ranges(self)


config.register(Preferences)

# G_k = sum of the named terms with these signs; G is summed in this order (float addition is not
# associative, so the order is part of the result). The epistemic term is +H, so it enters with -1.
# "contingency" (observation-aware planning) is <= 0: what being able to react to an observation saves.
TERMS = {"progress": +1, "lane": +1, "edges": +1, "comfort": +1, "collision": +1, "contingency": +1, "epistemic": -1}
# the Preferences field that turns each term on
SWITCHES = {**{name: f"use_{name}" for name in TERMS}, "contingency": "observation_aware"}


def _gauss_nll(x, mean, std):
    """-log N(x; mean, std^2) without its constant."""
    return 0.5 * jnp.square((x - mean) / std)


def ego_terms(ego_xy_m, ego_v_mps, ego_a_mps2, prefs: Preferences, env: EnvParams) -> dict:
    """-log P_d(o_e) terms that depend on the ego alone. Inputs (M, T, 2) -> dict of (M, T)."""
    half_w = 0.5 * env.ego_width_m
    y = ego_xy_m[..., 1]
    gap = jnp.minimum(y - half_w - env.road_right_edge_y_m, env.road_left_edge_y_m - (y + half_w))
    at_edge = jnp.clip(1.0 - gap / jnp.maximum(prefs.edge_margin_m, 1e-6), 0.0, 1.0)
    # cost-to-go beyond the horizon: the distance the plan ends behind a drive at the desired speed
    # (towards the goal) is priced at its last step, so waiting, which resolves nothing, is not free;
    # being ahead earns nothing, so the term does not push the speed above the desired one
    horizon = ego_xy_m.shape[-2]
    x_ref_m = jnp.minimum(ego_xy_m[..., 0, 0] + prefs.desired_speed_mps * (horizon - 1) * env.dt_s, env.goal_x_m)
    to_go_m = jnp.maximum(x_ref_m - ego_xy_m[..., -1, 0], 0.0)
    last = jnp.arange(ego_xy_m.shape[-2]) == ego_xy_m.shape[-2] - 1
    return {
        "progress": _gauss_nll(ego_v_mps[..., 0], prefs.desired_speed_mps, prefs.speed_std_mps)
        - prefs.goal_log_prob_per_m * to_go_m[..., None] * last,
        "lane": _gauss_nll(y, prefs.lane_center_y_m, prefs.lane_std_m),
        "edges": -prefs.edge_log_prob * at_edge,
        "comfort": _gauss_nll(ego_a_mps2[..., 0], 0.0, prefs.accel_lon_std_mps2)
        + _gauss_nll(ego_a_mps2[..., 1], 0.0, prefs.accel_lat_std_mps2),
    }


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


def soft_collision(ego_x_m, ego_y_m, ped_x_m, ped_y_m, prefs: Preferences, env: EnvParams):
    """Predicted o_c in [0, 1] for every (candidate, particle): 1 within the collision distance of the
    footprint, ramping to 0 at ``safety_margin_m`` further out (a smooth surrogate the sampler can climb).
    ego (..., M), ped (..., N) -> (..., M, N)."""
    ego_x, ego_y, ped_x, ped_y = ego_x_m[..., None], ego_y_m[..., None], ped_x_m[..., None, :], ped_y_m[..., None, :]
    return soft_collision_pairs(ego_x, ego_y, ped_x, ped_y, prefs, env)


def soft_collision_pairs(ego_x_m, ego_y_m, ped_x_m, ped_y_m, prefs: Preferences, env: EnvParams, margin_m=None,
                         standing=None):  # fmt: skip
    """``soft_collision`` of ego and pedestrian coordinates that broadcast against each other.

    ``margin_m`` (broadcasting too) replaces ``prefs.safety_margin_m``; with ``standing`` (broadcasting,
    in [0, 1]) the margin towards a standing pedestrian ahead of (or behind) the footprint blends to
    ``prefs.ahead_margin_m``, fully where the lateral gap is 0 and not at all from ``collision_dist_m`` on:
    room to steer round a pedestrian who stands in the ego's path."""
    margin = prefs.safety_margin_m if margin_m is None else margin_m
    dx, dy, dist = _footprint_gaps(ego_x_m, ego_y_m, ped_x_m, ped_y_m, env)
    if standing is not None:
        margin = _ahead_margin(margin, dx, dy, standing, prefs, env)
    return _ramp(dist, margin, env)


def soft_collision_split(ego_x_m, ego_y_m, ped_x_m, ped_y_m, prefs: Preferences, env: EnvParams, margin_m, standing):
    """``soft_collision_pairs`` with the margin ``margin_m`` alone and with the ahead margin of ``standing``
    as well, from one distance: (o_c, o_c with the ahead margin), each broadcast."""
    dx, dy, dist = _footprint_gaps(ego_x_m, ego_y_m, ped_x_m, ped_y_m, env)
    oc = _ramp(dist, margin_m, env)
    if prefs.standoff_flat:
        across = jnp.clip((env.collision_dist_m - dy) / prefs.standoff_fade_m, 0.0, 1.0) * standing
        return oc, jnp.maximum(oc, _ramp(dx, prefs.ahead_margin_m, env) * across)
    return oc, _ramp(dist, _ahead_margin(margin_m, dx, dy, standing, prefs, env), env)


def _footprint_gaps(ego_x_m, ego_y_m, ped_x_m, ped_y_m, env: EnvParams):
    """(dx, dy, distance) from the ego footprint to the pedestrian point [m], broadcast."""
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
        p_coll = blocks_to_steps(_collided_by_step(ego, peds, prefs, env), prefs.ped_term_stride, horizon)
    p_vis = visibility_probability(ego_xy_m, peds, prefs, env) if prefs.use_epistemic else jnp.zeros(ego_xy_m.shape[:2])
    return p_coll, p_vis


def visibility_probability(ego_xy_m, peds: PedFeatures, prefs: Preferences, env: EnvParams):
    """P(o_p) = sum_n w_n z_n f_v at the visibility steps, (M, T). ego_xy_m (M, T, 2)."""
    horizon = ego_xy_m.shape[1]
    ego = jnp.swapaxes(ego_xy_m[:, strided_steps(horizon, prefs.epistemic_stride)], 0, 1)
    p_vis = jnp.where(visibility(ego, peds, env), peds.weight, 0.0).sum(-1)
    return blocks_to_steps(p_vis, prefs.epistemic_stride, horizon)


def observation_aware_probabilities(ego_xy_m, ego_v_mps, peds: PedFeatures, prefs: Preferences, env: EnvParams):
    """``pedestrian_probabilities`` and the contingency (``contingent_terms``): P(o_c), P(o_p) (M, T) and the
    contingency (M,). The visibility at the collision steps serves the epistemic term too wherever its steps
    are among them."""
    horizon = ego_xy_m.shape[1]
    c_steps = list(strided_steps(horizon, prefs.ped_term_stride))
    v_steps = strided_steps(horizon, prefs.epistemic_stride)
    shared = prefs.use_epistemic and all(k in c_steps for k in v_steps)
    vis_blocks = [c_steps.index(k) for k in v_steps] if shared else []
    p_blocks, contingency, pv = contingent_terms(ego_xy_m, ego_v_mps, peds, prefs, env, vis_blocks)
    if shared:
        p_vis = blocks_to_steps(pv, prefs.epistemic_stride, horizon)
    elif prefs.use_epistemic:
        p_vis = visibility_probability(ego_xy_m, peds, prefs, env)
    else:
        p_vis = jnp.zeros(ego_xy_m.shape[:2])
    return blocks_to_steps(p_blocks, prefs.ped_term_stride, horizon), p_vis, contingency


def blocks_to_steps(x, stride: int, horizon: int):
    """(S, M) values of the blocks of ``stride`` steps -> (M, T): each block's value at each of its steps."""
    return jnp.repeat(x.T, stride, axis=-1)[:, :horizon]


def collision_log_probs(prefs: Preferences):
    """(log P_d(o_c = 1), log P_d(o_c = 0)); log P(0) = log(1 - e^{log P(1)})."""
    log_p1 = prefs.collision_log_prob
    return log_p1, jnp.log1p(-jnp.exp(jnp.minimum(log_p1, -1e-6)))


def _collided_by_step(ego_xy_m, peds: PedFeatures, prefs: Preferences, env: EnvParams):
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
    return _gauss_nll(decel, 0.0, prefs.accel_lon_std_mps2) * disc * geometric


def standing_blocks(coll_y_m, stride: int, speed_mps, env: EnvParams):
    """1 where a particle's rollout moves across at under ``speed_mps`` over a collision block, else 0; the
    first block takes its successor's value. coll_y_m (S_c, N) -> (S_c, N) float."""
    moved = jnp.abs(jnp.diff(coll_y_m, axis=0, prepend=coll_y_m[:1]))
    moved = moved.at[0].set(moved[min(1, coll_y_m.shape[0] - 1)])
    return (moved < speed_mps * stride * env.dt_s).astype(jnp.float32)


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


def contingent_terms(ego_xy_m, ego_v_mps, peds: PedFeatures, prefs: Preferences, env: EnvParams,
                     vis_blocks: Sequence[int] = ()):  # fmt: skip
    """Observation-aware collision risk, one (M, N) slab per collision step s (in cache at any size).

    For every (candidate m, particle n), the first collision step k_s at which the ego on m would see the
    particle tell its hypothesis apart (``peds.revealable`` and in view from m's eye) starts a reaction at
    action k_s + ``reaction_delay_steps``: the strongest brake, lateral motion held, at the exact braked
    positions (``braked_position``). Sightings are tested at the collision steps only, so one may count up
    to stride - 1 steps late (the safe side). The ego then takes whichever is cheaper for that particle:
    going on with the plan, or the reaction (its collision risk plus its comfort cost; the progress it
    loses is not charged, as the nominal plan keeps the pragmatic terms). The choice is made per particle,
    knowing which would collide: an optimistic (lower) bound on the contingent risk where particles that
    look alike at the sighting part later. A particle never told apart is scored on the plan (open loop).
    With ``margin_speed_mps`` the soft margin of both branches shrinks with the ego's speed there (the
    reaction's: the speed it brakes from), except towards a standing particle ahead (``ahead_margin_m``).
    The first block's o_c is also taken at the first step, the state the next action leads to, where a runner
    can cross the bumper between the collision steps (no reaction starts that early, so both branches share
    it; skipped where no particle is within reach, ``_with_first_step``).

    Returns the open-loop P(o_c) (S_c, M) (as ``_collided_by_step``), the contingency (M,): sum_n w_n of
    min(0, cost of reacting - cost of going on) in nats (<= 0: what being able to react saves, comfort
    included), and the visibility sum_n w_n f_v (len(vis_blocks), M) at the collision steps ``vis_blocks``
    (for the epistemic term, which shares the test). ego (M, T, 2)."""
    m, horizon = ego_xy_m.shape[:2]
    n = peds.weight.shape[0]
    stride, delay = prefs.ped_term_stride, prefs.reaction_delay_steps
    steps = strided_steps(horizon, stride)  # (S,)
    n_s = len(steps)
    starts = steps + delay
    n_b = int(np.sum(starts <= horizon - 1))  # reveals whose reaction starts within the horizon
    react_starts = np.maximum(starts[: max(n_b, 1)], 1)
    comfort = reaction_comfort(ego_v_mps, react_starts, prefs, env)  # (M, B)
    d = _block_discounts(horizon, stride, prefs.discount)
    ego = ego_xy_m[:, steps]  # (M, S, 2)
    eye = pedestrian.eye_xy(ego, env)
    w = peds.weight
    zeros = jnp.zeros((m, n))
    t_react = jnp.full((m, n), horizon, jnp.int32)  # first step of the reaction; T: none
    x0, y0, vx0, vy0, cost_react = zeros, zeros, zeros, zeros, zeros
    p_nom, p_vis = [], {}
    standing = None
    if prefs.margin_speed_mps > 0:
        standing = peds.standing

    split = standing is not None and not prefs.ahead_absorbing

    def oc_at(x, y, px, py, s, speed_mps):
        """Soft o_c at collision step s, the margin at the ego's speed: (absorbing o_c, o_c priced at this step
        only, or None). With ``ahead_absorbing`` off, the ahead margin is the second, the speed's the first."""
        if standing is None:
            return soft_collision_pairs(x, y, px, py, prefs, env), None
        if split:
            return soft_collision_split(x, y, px, py, prefs, env, speed_margin(speed_mps, prefs), standing[s][None])
        return soft_collision_pairs(x, y, px, py, prefs, env, speed_margin(speed_mps, prefs), standing[s][None]), None

    for s in range(n_s):
        ex, ey = ego[:, s, 0][:, None], ego[:, s, 1][:, None]
        px, py = peds.coll_x_m[s][None], peds.coll_y_m[s][None]
        ped = jnp.stack([px, py], -1)
        seen = ~geometry.hidden_by_slopes(eye[:, s, None], ped, peds.coll_k_min[s], peds.coll_k_max[s])
        if s in vis_blocks:
            p_vis[s] = jnp.where(seen, w, 0.0).sum(-1)
        if s < n_b:  # a reveal here starts a reaction at react_starts[s]; keep where it starts from
            new = seen & peds.revealable[s][None] & (t_react == horizon)
            i = react_starts[s] - 1
            t_react = jnp.where(new, react_starts[s], t_react)
            x0 = jnp.where(new, ego_xy_m[:, i, 0][:, None], x0)
            y0 = jnp.where(new, ego_xy_m[:, i, 1][:, None], y0)
            vx0 = jnp.where(new, ego_v_mps[:, i, 0][:, None], vx0)
            vy0 = jnp.where(new, ego_v_mps[:, i, 1][:, None], vy0)
            cost_react = jnp.where(new, comfort[:, s][:, None], cost_react)
        oc, oc_step = oc_at(ex, ey, px, py, s, ego_v_mps[:, steps[s], 0][:, None])
        if s == 0:  # the next state too: a runner can cross the bumper within a block
            oc, oc_step = _with_first_step(oc, oc_step, ego_xy_m[:, 0], ego_v_mps[:, 0, 0], peds.first_xy_m,
                                           None if standing is None else standing[0], oc_at, prefs, env)
        lag = (steps[s] + 1 - t_react).astype(jnp.float32)  # brake steps taken by step k_s
        bx, by = braked_position(x0, y0, vx0, vy0, lag, env)
        braked, braked_step = oc_at(bx, by, px, py, s, vx0)
        oc_br = jnp.where(lag >= 1, braked, oc)
        cm_nom = oc if s == 0 else jnp.maximum(cm_nom, oc)
        cm_br = oc_br if s == 0 else jnp.maximum(cm_br, oc_br)
        if split:  # this step's P(o_c): the collided-by-now o_c or the stand-off here, whichever is larger
            now_nom = jnp.maximum(cm_nom, oc_step)
            now_br = jnp.maximum(cm_br, jnp.where(lag >= 1, braked_step, oc_step))
        else:
            now_nom, now_br = cm_nom, cm_br
        p_nom.append(now_nom @ w)
        gap = d[s] * (now_br - now_nom)
        extra = gap if s == 0 else extra + gap
    log_p1, log_p0 = collision_log_probs(prefs)
    per_oc = log_p0 - log_p1  # nats per unit of discounted o_c
    saving = jnp.minimum(per_oc * extra + cost_react, 0.0)  # (M, N): 0 where going on is cheaper
    return jnp.stack(p_nom), saving @ w, jnp.stack([p_vis[s] for s in vis_blocks]) if vis_blocks else None


def _with_first_step(oc, oc_step, ego_xy_m, ego_vx_mps, ped_xy_m, standing, oc_at, prefs: Preferences,
                     env: EnvParams):  # fmt: skip
    """The first block's (oc, oc_step) (M, N), each the larger of its own and the first step's, where ego_xy_m
    (M, 2), ego_vx_mps (M,) and ped_xy_m (2, N) are the first step's, standing (N,) the first block's (or None).

    Skipped (lax.cond) when no particle comes within reach of the box round every candidate's footprint: there
    the first step's o_c is 0 and the max changes nothing, so the result is the same and the (M, N) slab is
    spared in almost every step (on one core, +4 ms a step at M = 400, N = 500 where it runs)."""
    px, py = ped_xy_m
    # the footprint at the candidate position nearest each particle, per axis, is the box's nearest point
    near_x = jnp.clip(px, ego_xy_m[:, 0].min(), ego_xy_m[:, 0].max())
    near_y = jnp.clip(py, ego_xy_m[:, 1].min(), ego_xy_m[:, 1].max())
    _, _, gap_m = _footprint_gaps(near_x, near_y, px, py, env)
    # o_c > 0 needs a gap under collision_dist + margin (the margin at most safety_margin); towards a standing
    # particle, the ahead margin's under collision_dist + ahead_margin (the stand-off's: dx under that, dy under
    # collision_dist)
    near = gap_m < env.collision_dist_m + prefs.safety_margin_m
    if standing is not None:
        near = near | ((standing > 0) & (gap_m < 2.0 * env.collision_dist_m + prefs.ahead_margin_m))
    near = jnp.any(near)

    def check(oc, oc_step):
        oc1, oc1_step = oc_at(ego_xy_m[:, 0][:, None], ego_xy_m[:, 1][:, None], px[None], py[None], 0,
                              ego_vx_mps[:, None])
        return jnp.maximum(oc, oc1), None if oc_step is None else jnp.maximum(oc_step, oc1_step)

    return jax.lax.cond(near, check, lambda oc, oc_step: (oc, oc_step), oc, oc_step)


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
