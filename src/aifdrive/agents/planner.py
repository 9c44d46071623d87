"""MPPI-CEM: sample M action sequences K times, refitting a Gaussian to the elites after each of the
first K - 1, then take the MPPI average of the K-th set with weights exp(-G / lambda) (paper 3.5).

The generic ``plan`` knows nothing of pedestrians: it minimises any ``cost_fn(actions (M, T, 2)) -> G (M,)``.
Sequences are perturbed with noise drawn at knots every ``knot_every`` steps and interpolated linearly
(smooth, low-dimensional exploration), around a mean warm-started from the previous plan shifted by one step.
Candidates are clipped to the ego's acceleration limits before they are scored, so the plan is feasible.

``plan_step`` is the planning step the planning agents share (active inference, reactive, rule-based):
``plan`` with the expected free energy (``efe``) of the ego's rollouts against given pedestrian rollouts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive import config
from aifdrive.agents import efe, features, preferences
from aifdrive.config import ranged
from aifdrive.world.params import EnvParams
from aifdrive.world.scenario import clip_action, ego_step


@dataclass(frozen=True)
class PlannerParams:
    n_policies: int = ranged(100, 2, 100_000, static=True, doc="M, candidate action sequences per CEM iteration")
    horizon: int = ranged(40, 1, 1000, static=True, doc="T, steps")
    cem_iters: int = ranged(8, 1, 100, static=True, doc="K, sampling iterations: K - 1 CEM refits, then the MPPI average")
    n_elites: int = ranged(10, 1, 100_000, static=True, doc="elites of each CEM refit")
    knot_every: int = ranged(5, 1, 1000, static=True, doc="steps between noise knots")
    temperature: float = ranged(1.0, 0.0, 1e6, open_lo=True, doc="lambda of the MPPI weights exp(-G/lambda)")
    init_std_lon_mps2: float = ranged(2.0, 0.0, 50.0, open_lo=True)
    init_std_lat_mps2: float = ranged(1.0, 0.0, 50.0, open_lo=True)
    min_std_mps2: float = ranged(0.05, 0.0, 50.0, doc="floor of the refitted std")
    cem_smoothing: float = ranged(0.2, 0.0, 1.0, doc="share of the old mean/std kept at each refit")
    primitive_share: float = ranged(0.16, 0.0, 0.5, static=True,
                                    doc="share of every sample set given a constant longitudinal acceleration (brake .. throttle)")
    lateral_primitive_share: float = ranged(0.16, 0.0, 0.5, static=True,
                                            doc="share of every sample set that steers to one of four lateral targets "
                                                "(``lateral_primitives``) at a constant longitudinal acceleration; 0: none")
    crawl_speed_mps: float = ranged(1.5, 0.0, 50.0, static=True,
                                    doc="with lateral primitives: their second longitudinal level (the half brake) "
                                        "tracks this speed instead; 0: the constant levels (the baselines: 2)")

    def __post_init__(self):
        if config.is_concrete(self):
            config.check_ranges(self)
            if self.n_elites > self.n_policies:
                raise ValueError(f"n_elites must be at most n_policies ({self.n_policies}); got {self.n_elites}")


config.register(PlannerParams)


def n_primitives(pp: PlannerParams) -> int:
    """round(primitive_share M) (16 at M = 100), never the mean's slot 0."""
    return min(round(pp.primitive_share * pp.n_policies), pp.n_policies - 1)


def n_lateral_primitives(pp: PlannerParams) -> int:
    """round(lateral_primitive_share M), in the slots after the longitudinal primitives."""
    return min(round(pp.lateral_primitive_share * pp.n_policies), pp.n_policies - 1 - n_primitives(pp))


class PlanResult(NamedTuple):
    actions_mps2: jax.Array  # (T, 2) the MPPI plan
    cost: jax.Array  # () G of the plan's sample set's best candidate
    std_mps2: jax.Array  # (T, 2) final sampling std
    weights: jax.Array  # (M,) MPPI weights of the last sample set
    candidates_mps2: jax.Array  # (M, T, 2) the last sample set (what ``agents.explain`` compares the plan with)
    costs: jax.Array  # (M,) their G


def rollout_ego(xy_m, v_mps, actions_mps2, env: EnvParams):
    """Ego states along action sequences. xy, v (2,); actions (M, T, 2) -> xy, v, a each (M, T, 2)."""
    m = actions_mps2.shape[0]

    def body(carry, a):
        xy, v = carry
        xy, v, acc = ego_step(xy, v, a, env)
        return (xy, v), (xy, v, acc)

    init = (jnp.broadcast_to(xy_m, (m, 2)), jnp.broadcast_to(v_mps, (m, 2)))
    _, (xs, vs, accs) = jax.lax.scan(body, init, jnp.swapaxes(actions_mps2, 0, 1))
    return jnp.swapaxes(xs, 0, 1), jnp.swapaxes(vs, 0, 1), jnp.swapaxes(accs, 0, 1)


def smooth_noise(key, m: int, horizon: int, knot_every: int):
    """Standard normal noise (m, T, 2) drawn at knots and linearly interpolated between them.

    Antithetic: the second half of the sequences mirrors the first (noise -eps beside +eps), a standard
    MPPI variance reduction that also halves the draws (random draws are a sizeable share of a planning step).
    """
    interp = knot_interpolation(horizon, knot_every)
    half = jax.random.normal(key, (-(-m // 2), interp.shape[1], 2))
    knots = jnp.concatenate([half, -half])[:m]
    return jnp.einsum("tk,mkc->mtc", interp, knots)


def knot_interpolation(horizon: int, knot_every: int):
    """Linear interpolation between knots every ``knot_every`` steps as a (T, ceil(T / knot_every) + 1) matrix:
    one small matmul instead of two gathers."""
    n_knots = -(-horizon // knot_every) + 1
    pos = jnp.arange(horizon) / knot_every
    lo = jnp.floor(pos).astype(jnp.int32)
    frac = pos - lo
    return jax.nn.one_hot(lo, n_knots) * (1.0 - frac)[:, None] + jax.nn.one_hot(lo + 1, n_knots) * frac[:, None]


def initial_std(pp: PlannerParams):
    return jnp.broadcast_to(jnp.array([pp.init_std_lon_mps2, pp.init_std_lat_mps2]), (pp.horizon, 2))


def shift_plan(actions_mps2):
    """Warm start: drop the executed first action, repeat the last. (T, 2) -> (T, 2)."""
    return jnp.concatenate([actions_mps2[1:], actions_mps2[-1:]], axis=0)


def primitive_levels_mps2(env: EnvParams):
    """The primitives' 4 longitudinal accelerations (4,), evenly from the strongest braking to full throttle."""
    return jnp.linspace(env.ego_accel_lon_min_mps2, env.ego_accel_lon_max_mps2, 4)


def with_primitives(cand, n: int, env: EnvParams):
    """Give candidates 1..n a constant longitudinal acceleration, cycling through 4 levels evenly from the
    strongest braking to full throttle; their lateral profiles stay as sampled. cand (M, T, 2).

    Why: the Gaussian around a warm start cannot leave a braking plan once the car stands (braking at
    rest costs nothing, so the mean drifts to hard braking and "go" lies many std away); these give the
    refit a way out at every step (going, with varied swerves) and always offer a full brake."""
    levels = primitive_levels_mps2(env)
    lon = jnp.broadcast_to(levels[jnp.arange(n) % 4][:, None], (n, cand.shape[1]))
    return cand.at[1 : 1 + n, :, 0].set(lon)


def lateral_targets_m(env: EnvParams, inset_m=0.3):
    """The lateral primitives' targets (4,): the lowest y the footprint keeps ``inset_m`` inside the right road
    edge, the ego lane's centre, the lane line, and the highest y ``inset_m`` inside the left edge."""
    half_w = 0.5 * env.ego_width_m
    right = env.road_right_edge_y_m
    return jnp.array([right + half_w + inset_m, right + 0.5 * env.lane_width_m, right + env.lane_width_m,
                      env.road_left_edge_y_m - half_w - inset_m])  # fmt: skip


def primitive_inset_m(prefs: preferences.Preferences) -> float:
    """How far inside the road edges the lateral primitives aim: just inside the edge cost."""
    return prefs.edge_margin_m + 0.05


# the lateral primitives' PD law: gain and damping, near critically damped
_LATERAL_GAIN_PER_S2, _LATERAL_DAMPING_PER_S = 2.0, 2.5


def lateral_primitives(y_m, vy_mps, horizon: int, env: EnvParams, inset_m=0.3):
    """Lateral accelerations (4, T) that steer the ego from (y, vy) to each of ``lateral_targets_m``: a PD
    law (near critically damped) run open loop on the lateral motion alone, clipped to the ego's limits.

    Why: a pass round a pedestrian who stands in the lane is a shift of 2-4 m and then a drive, which the
    smooth noise around a standing plan almost never draws; these offer it at every step."""
    targets = lateral_targets_m(env, inset_m)
    a_max, vy_max, dt = env.ego_accel_lat_max_mps2, env.ego_lat_speed_max_mps, env.dt_s

    def body(carry, _):
        y, vy = carry
        a = jnp.clip(_LATERAL_GAIN_PER_S2 * (targets - y) - _LATERAL_DAMPING_PER_S * vy, -a_max, a_max)
        vy = jnp.clip(vy + a * dt, -vy_max, vy_max)
        return (y + vy * dt, vy), a

    _, a = jax.lax.scan(body, (jnp.full(4, y_m), jnp.full(4, vy_mps)), None, length=horizon)
    return a.T


def crawl_profile(vx_mps, speed_mps: float, horizon: int, env: EnvParams, gain_per_s=2.0):
    """Longitudinal accelerations (T,) that take the ego from vx to ``speed_mps`` and hold it (a P law run open
    loop)."""

    def body(v, _):
        a = jnp.clip(gain_per_s * (speed_mps - v), env.ego_accel_lon_min_mps2, env.ego_accel_lon_max_mps2)
        return jnp.maximum(v + a * env.dt_s, 0.0), a

    _, a = jax.lax.scan(body, vx_mps, None, length=horizon)
    return a


def primitive_lon_profiles(vx_mps, pp: PlannerParams, env: EnvParams):
    """The lateral primitives' 4 longitudinal profiles (4, T): the constant levels of ``with_primitives``, the
    second (the half brake) replaced by ``crawl_profile`` when ``crawl_speed_mps`` > 0."""
    levels = jnp.broadcast_to(primitive_levels_mps2(env)[:, None], (4, pp.horizon))
    if pp.crawl_speed_mps > 0:
        levels = levels.at[1].set(crawl_profile(vx_mps, pp.crawl_speed_mps, pp.horizon, env))
    return levels


def with_lateral_primitives(cand, start: int, n: int, lateral_mps2, lon_mps2):
    """Give candidates start..start + n - 1 the lateral profiles ``lateral_mps2`` (L, T) at the 4 longitudinal
    profiles ``lon_mps2`` (4, T) (``primitive_lon_profiles``): candidate start + i takes longitudinal profile
    i mod 4 and lateral profile (i // 4) mod L, so 16 cover every pair of 4 targets. cand (M, T, 2)."""
    idx = jnp.arange(n)
    lon = lon_mps2[idx % 4]
    lat = lateral_mps2[(idx // 4) % lateral_mps2.shape[0]]
    return cand.at[start : start + n].set(jnp.stack([lon, lat], axis=-1))


def _sample(key, mean, std, pp: PlannerParams, env: EnvParams, primitives_mps2=None):
    noise = smooth_noise(key, pp.n_policies, pp.horizon, pp.knot_every)
    cand = mean[None] + std[None] * noise.at[0].set(0.0)  # keep the current mean among the candidates
    cand = with_primitives(cand, n_primitives(pp), env)
    if primitives_mps2 is not None:
        cand = with_lateral_primitives(cand, 1 + n_primitives(pp), n_lateral_primitives(pp), *primitives_mps2)
    return clip_action(cand, env)


def plan(key, mean_mps2, cost_fn, pp: PlannerParams, env: EnvParams, primitives_mps2=None) -> PlanResult:
    """One planning step. mean (T, 2) warm start; cost_fn(actions (M, T, 2)) -> G (M,); primitives_mps2 the
    lateral primitives' (lateral (4, T), longitudinal (4, T)) profiles (``lateral_primitives``,
    ``primitive_lon_profiles``; used when ``lateral_primitive_share`` > 0)."""
    std = initial_std(pp)

    def cem_iter(carry, k):
        mean, std = carry
        cand = _sample(k, mean, std, pp, env, primitives_mps2)
        cost = cost_fn(cand)
        _, idx = jax.lax.top_k(-cost, pp.n_elites)
        elites = cand[idx]
        a = pp.cem_smoothing
        new_mean = a * mean + (1 - a) * elites.mean(0)
        new_std = jnp.maximum(a * std + (1 - a) * elites.std(0), pp.min_std_mps2)
        return (new_mean, new_std), None

    # K iterations in all: K - 1 CEM refits, then the MPPI average over the K-th sample set
    keys = jax.random.split(key, max(pp.cem_iters, 1))
    (mean, std), _ = jax.lax.scan(cem_iter, (mean_mps2, std), keys[:-1])
    cand = _sample(keys[-1], mean, std, pp, env, primitives_mps2)
    cost = cost_fn(cand)
    w = jax.nn.softmax(-(cost - cost.min()) / pp.temperature)
    actions = clip_action(jnp.einsum("m,mtc->tc", w, cand), env)
    return PlanResult(actions_mps2=actions, cost=cost.min(), std_mps2=std, weights=w, candidates_mps2=cand, costs=cost)


class Ego(NamedTuple):
    """The ego now: position and velocity (2,) each, and its last plan (T, 2), the next step's warm start
    (``plan_step`` only)."""

    xy_m: jax.Array
    v_mps: jax.Array
    plan_mps2: jax.Array | None = None


class Pedestrians(NamedTuple):
    """The pedestrian hypotheses a plan is scored against."""

    xy_m: jax.Array  # (N, T, 2) their rollouts at steps 1..T
    weight: jax.Array  # (N,) w_n z_n
    seen_now: jax.Array | None = None  # (N,) bool: in view now (observation-aware planning; default all)
    expected: jax.Array | None = None  # (N,) bool: the belief's own rollout, not an injected maneuver (default all)


def plan_costs(ego: Ego, peds: Pedestrians, prefs: preferences.Preferences, env: EnvParams):
    """cost_fn for ``plan``: actions (M, T, 2) -> (G (M,), discounted terms dict of (M,)), for the ego now against
    the pedestrian hypotheses (``features.pedestrian_features``)."""
    ego_xy_m, ego_v_mps = ego.xy_m, ego.v_mps
    # once, shared by all candidates
    feats = features.pedestrian_features(peds.xy_m, peds.weight, prefs, env, peds.seen_now, peds.expected)

    def score(actions_mps2):
        xy, v, a = rollout_ego(ego_xy_m, ego_v_mps, actions_mps2, env)
        terms = efe.step_terms(xy, v, a, feats, prefs, env)
        return efe.expected_free_energy(terms, prefs)

    def cost_fn(actions_mps2):
        m = actions_mps2.shape[0]
        if m <= CANDIDATE_CHUNK:
            return score(actions_mps2)
        # chunks of CANDIDATE_CHUNK candidates, one after another (the last padded with copies of the first)
        n_chunks = -(-m // CANDIDATE_CHUNK)
        pad = jnp.broadcast_to(actions_mps2[:1], (n_chunks * CANDIDATE_CHUNK - m, *actions_mps2.shape[1:]))
        chunks = jnp.concatenate([actions_mps2, pad]).reshape(n_chunks, CANDIDATE_CHUNK, *actions_mps2.shape[1:])
        g, sums = jax.lax.map(score, chunks)
        unchunk = lambda x: x.reshape(-1)[:m]
        return unchunk(g), {k: unchunk(v) for k, v in sums.items()}

    return cost_fn


# Tuning constant: the most candidates scored at once. More are scored in chunks of this many, one after another,
# so that the (candidate, particle) slabs of the pedestrian terms stay in cache. Measured on one core of a 2-core
# AMD EPYC (1 MB of L2 a core), one cost evaluation at M = 400, N = 500: 13.7 ms whole, 12.2 ms in chunks of 100,
# 12.1 of 50, 12.4 of 25. At M <= 100 (every committed result) nothing changes.
CANDIDATE_CHUNK = 100


def plan_step(key, ego: Ego, peds: Pedestrians, pp: PlannerParams, prefs: preferences.Preferences, env: EnvParams):
    """Warm-started (``ego.plan_mps2``) MPPI-CEM against pedestrian rollouts, scored by the EFE.

    Returns (PlanResult, the plan's discounted terms dict of (), planned ego xy (T, 2))."""
    cost_fn = plan_costs(ego, peds, prefs, env)
    primitives = None
    if n_lateral_primitives(pp):
        inset = primitive_inset_m(prefs)
        primitives = (lateral_primitives(ego.xy_m[1], ego.v_mps[1], pp.horizon, env, inset_m=inset),
                      primitive_lon_profiles(ego.v_mps[0], pp, env))  # fmt: skip
    res = plan(key, shift_plan(ego.plan_mps2), lambda a: cost_fn(a)[0], pp, env, primitives)
    _, terms = cost_fn(res.actions_mps2[None])
    planned_xy, _, _ = rollout_ego(ego.xy_m, ego.v_mps, res.actions_mps2[None], env)
    return res, {k: v[0] for k, v in terms.items()}, planned_xy[0]
