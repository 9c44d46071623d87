"""Belief over the hidden pedestrian: a Rao-Blackwellised particle filter with Conditional Reset (paper 3.4).

Each of N particles carries a discrete hypothesis — existence ``z`` in {0, 1}, behaviour ``crossing``
(standing still / crossing at ``cross_speed_mps``) and its hiding place, the anchor s_p0 — and, given
it, a Gaussian N(mean, cov) over the pedestrian's kinematics (x, y, vx, vy) kept by a Kalman filter.
The discrete part is sampled, the continuous part is exact given it (Doucet et al. 2000).

One filter step, ``update(key, belief, obs, env_params, bparams)``, is ``predict`` then ``correct``:

1. ``predict``: sample crossing onsets / stops (hazards), Kalman-predict every particle;
2. ``predicted_observation`` o_p = z & f_v(ego, mean), occlusion resolved o_r = f_v(ego, mean) | f_v(ego, anchor);
3. ``conditional_reset``: where o_p = 0 was observed and o_r = 0, kinematics go back to the anchor;
4. ``log_likelihood``: the Bernoulli filter's update for at most one detection (Ristic et al. 2013): a
   z=1 particle weighs (1 - p_D(x)) + p_D(x) g(y | x) / kappa, a z=0 particle 1, with p_D(x) visibility-
   informed (about 0 in the truck's shadow) and kappa the Poisson clutter intensity; B_t(z_p) = sum w z is
   the Bernoulli existence probability. A "birth" hypothesis (``birth_log_evidence``) explains a detection
   in view that no particle expected;
5. ``kalman_update`` of the particles that explain the detection;
6. ``normalise``; ``resample`` systematically (when the ESS is low, and whenever births enter).

B_0 is ``prior.init``; the sensor noise and the standing time read from the detections, which set fields of
``BeliefParams`` for a step, are in ``detections``. Everything is a pure function of explicit pytrees; PRNG keys
are passed in. ``docs/model.md`` (section "Belief") gives the model, every default and the reason for it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive import config
from aifdrive.agents.filtering import (Conditioned, condition_on_position, effective_sample_size, indices_with_births,
                                       kalman_predict)
from aifdrive.config import ranged
from aifdrive.world import geometry
from aifdrive.world import scenario
from aifdrive.world.params import EnvParams


@dataclass(frozen=True)
class BeliefParams:
    """What the agent assumes about the pedestrian and how it filters. Units in the names."""

    # -- size and ablation switch (static: change shapes / code paths)
    n_particles: int = ranged(100, 1, 100_000, static=True, doc="N")
    use_conditional_reset: bool = ranged(True, static=True, doc="the paper's ablation switch")
    # -- prior
    b0: float = ranged(0.8, 0.0, 1.0, doc="B0(z_p): prior probability that a pedestrian is there")
    hide_depth_m: float = ranged(4.0, 0.0, 50.0, open_lo=True,
                                 doc="prior hiding places: x in [truck far end, + this], y over the truck's width")  # fmt: skip
    prior_candidates: int = ranged(16, 1, 1024, static=True,
                                   doc="rejection sampling of hidden anchors: candidates per particle")  # fmt: skip
    # -- behaviour (discrete hypotheses)
    hazard_per_s: float = ranged(1.0, 0.0, 100.0, doc="rate at which a standing pedestrian starts to cross")
    # the standing prior (docs/model.md, "Standing prior"): how long a pedestrian seen standing stays, a cure-rate
    # gamma fitted to the standing spells of the suite's train split (benchmarks/standing_spells.py)
    standing_prior: bool = ranged(True, static=True,
                                  doc="the onset hazard of a pedestrian seen standing follows the standing prior; "
                                      "False: the paper's constant hazard_per_s")  # fmt: skip
    stay_prob: float = ranged(0.375, 0.0, 1.0, doc="pi: probability that a standing pedestrian never walks on")
    stand_shape: float = ranged(1.20, 0.0, 100.0, open_lo=True, doc="k: gamma shape of the spells that end in a walk")
    stand_scale_s: float = ranged(0.317, 0.0, 100.0, open_lo=True, doc="theta: their gamma scale")
    settled_within_s: float = ranged(4.0, 0.0, 100.0, open_lo=True,
                                     doc="settled: walks on within this long with probability under settled_prob")  # fmt: skip
    settled_prob: float = ranged(0.1, 0.0, 1.0, doc="see settled_within_s")
    settle_radius_m: float = ranged(0.3, 0.0, 10.0, open_lo=True,
                                    doc="detections within this (or 3 meas_std_m) of where it has stood count as standing")  # fmt: skip
    stop_hazard_per_s: float = ranged(0.2, 0.0, 100.0, doc="rate at which a crossing pedestrian stops")
    turn_hazard_per_s: float = ranged(0.2, 0.0, 100.0, doc="rate at which a crossing pedestrian turns back")
    cross_speed_lo_mps: float = ranged(1.0, 0.0, 20.0, doc="crossing speed of a hypothesis ~ U(lo, hi), drawn at onset")
    cross_speed_hi_mps: float = ranged(8.0, 0.0, 20.0)
    # -- linear-Gaussian kinematics given the hypothesis
    vel_relax_s: float = ranged(0.5, 0.0, 100.0, open_lo=True,
                                doc="velocity relaxes to its target (0 / cross speed) with this time constant")  # fmt: skip
    accel_noise_std_mps2: float = ranged(3.0, 0.0, 100.0, doc="lateral white-acceleration process noise")
    lon_accel_noise_std_mps2: float = ranged(0.3, 0.0, 100.0, doc="longitudinal process noise (pedestrians walk across)")
    init_pos_std_m: float = ranged(0.5, 0.0, 10.0, open_lo=True, doc="position std at the anchor")
    init_vel_std_mps: float = ranged(0.5, 0.0, 20.0, open_lo=True, doc="velocity std at the anchor")
    # -- sensor model (SENSOR_FIELDS): the sensor the agent is told it has, not the world's (docs/model.md, Belief)
    meas_std_m: float = ranged(0.1, 0.0, 10.0, open_lo=True, doc="position noise: R = meas_std^2 I")
    noise_window: int = ranged(20, 0, 1000, static=True,
                               doc="the sensor's noise is read from the median of the last this many second differences "
                                   "of the detections (adapt_noise); meas_std_m is its floor. 0: the told meas_std_m only")  # fmt: skip
    p_detect: float = ranged(0.9, 0.0, 1.0, open_lo=True, doc="p_D of a pedestrian in view")
    p_detect_hidden: float = ranged(0.0, 0.0, 1.0, doc="p_D of a pedestrian in the truck's shadow")
    clutter_rate_per_step: float = ranged(0.05, 0.0, 100.0, doc="Poisson rate of false detections per step")
    clutter_area_m2: float = ranged(400.0, 0.0, 1e8, open_lo=True,
                                    doc="area the sensor reports in: clutter and births are uniform over it")  # fmt: skip
    latency_s: float = ranged(0.0, 0.0, 1.5, doc="age of a detection: the filter tracks the pedestrian as it was "
                                                   "then, the planner extrapolates its particles to now (extrapolate)")
    gate_sigma: float = ranged(10.0, 0.0, 1e3, open_lo=True,
                               doc="validation gate: a detection farther than this many sigma (Mahalanobis) is never a particle's own")  # fmt: skip
    collision_obs_error: float = ranged(0.01, 0.0, 0.5, open_lo=True, doc="P(o_c differs from the predicted collision)")
    # -- birth: a detection where no particle expected one
    birth_prob: float = ranged(0.01, 0.0, 1.0, doc="per-step prior of a pedestrian appearing where no particle expected it")
    birth_fraction: float = ranged(0.05, 0.0, 0.5, static=True, doc="share of particle slots given to births at a detection")
    birth_vel_std_mps: float = ranged(3.0, 0.0, 20.0, open_lo=True, doc="lateral velocity std of a born particle")
    # -- resampling
    resample_ess_frac: float = ranged(0.5, 0.0, 1.0, doc="resample when ESS < this * N (and at every detection)")

    def __post_init__(self):
        if not isinstance(self.n_particles, int) or isinstance(self.n_particles, bool):
            raise ValueError(f"n_particles must be an int in [1, 100000]; got {self.n_particles!r}")
        if not isinstance(self.use_conditional_reset, bool):
            raise ValueError(f"use_conditional_reset must be a bool; got {self.use_conditional_reset!r}")
        if config.is_concrete(self):
            config.check_ranges(self)
            if self.cross_speed_lo_mps > self.cross_speed_hi_mps:
                raise ValueError(f"cross_speed_lo_mps ({self.cross_speed_lo_mps}) must not exceed "
                                 f"cross_speed_hi_mps ({self.cross_speed_hi_mps})")  # fmt: skip
            if self.p_detect_hidden > self.p_detect:
                raise ValueError(f"p_detect_hidden ({self.p_detect_hidden}) must not exceed p_detect ({self.p_detect})")
            if self.n_birth >= self.n_particles:
                raise ValueError(f"birth_fraction ({self.birth_fraction}) leaves no particle for the prior "
                                 f"with n_particles={self.n_particles}")  # fmt: skip

    @property
    def n_birth(self) -> int:
        """Particle slots that births take at a detection (static)."""
        return 0 if self.birth_fraction == 0 else max(1, round(self.birth_fraction * self.n_particles))

    def replace(self, **changes) -> "BeliefParams":
        return config.replace(self, **changes)

    def to_dict(self) -> dict:
        return config.to_dict(self)


config.register(BeliefParams)

# The agent's sensor model: what it is told of its detector (position noise, p_D in view and in the shadow,
# Poisson clutter, latency). The world's faults (world.sensor) are the world's; an evaluation may tell the
# agent of them by setting these.
SENSOR_FIELDS = ("meas_std_m", "p_detect", "p_detect_hidden", "clutter_rate_per_step", "clutter_area_m2", "latency_s")


class Belief(NamedTuple):
    log_w: jax.Array  # (N,) normalised log-weights (logsumexp == 0)
    z: jax.Array  # (N,) float32 in {0., 1.}: existence hypothesis z_p
    mean: jax.Array  # (N, 4) Kalman mean of (x, y, vx, vy) [m, m/s]
    cov: jax.Array  # (N, 4, 4) Kalman covariance, symmetric positive definite
    anchor: jax.Array  # (N, 4) s_p0: the particle's hiding place (position, zero velocity)
    crossing: jax.Array  # (N,) bool: "has started to cross"
    cross_speed_mps: jax.Array  # (N,) lateral target speed if crossing (< 0: turning back); standing: the one it would start at


def transition_matrices(bparams: BeliefParams, env_params: EnvParams):
    """Linear model given the behavioural hypothesis: s' = F s + B v_target + w, w ~ N(0, Q).

    The velocity is a first-order lag towards its target (0 standing, the cross speed crossing; the
    longitudinal target is always 0) with time constant ``vel_relax_s``, discretised exactly; Q is
    the discrete white-noise-acceleration model (acceleration constant over a step).
    Returns F (4, 4), B (4,) (the control input of the scalar lateral target speed), Q (4, 4).
    """
    dt, tau = env_params.dt_s, bparams.vel_relax_s
    a = jnp.exp(-dt / tau)  # velocity retained over a step
    b = tau * (1.0 - a)  # distance covered per unit of initial velocity
    z = jnp.zeros_like(a)
    o = jnp.ones_like(a)
    F = jnp.stack([
        jnp.stack([o, z, b, z]), jnp.stack([z, o, z, b]), jnp.stack([z, z, a, z]), jnp.stack([z, z, z, a]),
    ]).astype(jnp.float32)  # fmt: skip
    B = jnp.stack([z, dt - b, z, 1.0 - a]).astype(jnp.float32)
    g_pos, g_vel = 0.5 * dt**2, dt
    q_lon, q_lat = bparams.lon_accel_noise_std_mps2**2, bparams.accel_noise_std_mps2**2
    Q = jnp.zeros((4, 4), jnp.float32)
    for pos, vel, q in ((0, 2, q_lon), (1, 3, q_lat)):
        Q = Q.at[pos, pos].set(q * g_pos**2).at[vel, vel].set(q * g_vel**2)
        Q = Q.at[pos, vel].set(q * g_pos * g_vel).at[vel, pos].set(q * g_pos * g_vel)
    return F, B, Q


def target_speed(crossing, cross_speed_mps):
    """Lateral target speed [m/s] of a behavioural hypothesis. Shapes (...,)."""
    return jnp.where(crossing, cross_speed_mps, 0.0)


def mean_dynamics(mean, crossing, cross_speed_mps, bparams: BeliefParams, env_params: EnvParams):
    """The Kalman filter's mean transition (no noise): mean (..., 4), crossing (...,), speed (...,) -> (..., 4).

    The planner rolls particles forward with this, so rollouts and filter agree. ``cross_speed_mps``
    may be any signed lateral target speed (e.g. a Reverse maneuver).
    """
    F, B, _ = transition_matrices(bparams, env_params)
    v_t = target_speed(crossing, cross_speed_mps)
    return mean @ F.T + v_t[..., None] * B


def observation_matrices(bparams: BeliefParams):
    """H (2, 4): a detection measures the position (of the time it was taken: ``extrapolate``); R (2, 2) the
    agent's measurement noise."""
    H = jnp.concatenate([jnp.eye(2, dtype=jnp.float32), jnp.zeros((2, 2), jnp.float32)], axis=1)
    return H, jnp.eye(2, dtype=jnp.float32) * bparams.meas_std_m**2


def latency_steps(bparams: BeliefParams, env_params: EnvParams):
    """() int32: the detection's age ``latency_s`` in whole steps of the world's ``dt_s``."""
    return jnp.round(bparams.latency_s / env_params.dt_s).astype(jnp.int32)


def extrapolate(belief: Belief, n_steps, bparams: BeliefParams, env_params: EnvParams) -> Belief:
    """The belief ``n_steps`` (() int, traced) on, means only, under the mean dynamics with each particle's mode held:
    where particles filtered on a detection ``n_steps`` old are now. 0 steps: the belief itself.

    Why: with a latency the filter conditions each detection on the state of its own time, exactly (H = [I, 0]),
    and only the planner, which needs the present, predicts on; conditioning the present state on an old position
    through constant velocity (x - latency v) reads a walker's start or stop as a jump in its velocity."""
    step = lambda _, mean: mean_dynamics(mean, belief.crossing, belief.cross_speed_mps, bparams, env_params)
    return belief._replace(mean=jax.lax.fori_loop(0, n_steps, step, belief.mean))


def anchor_cov(bparams: BeliefParams):
    """(4, 4) covariance of a particle at its anchor (initial and after a reset)."""
    s = jnp.stack([bparams.init_pos_std_m, bparams.init_pos_std_m, bparams.init_vel_std_mps, bparams.init_vel_std_mps])
    return jnp.diag(s**2).astype(jnp.float32)



def speed_from_uniform(u, bparams: BeliefParams):
    """U(0, 1) draws -> crossing speeds ~ U(cross_speed_lo, cross_speed_hi)."""
    return bparams.cross_speed_lo_mps + u * (bparams.cross_speed_hi_mps - bparams.cross_speed_lo_mps)


def sample_behaviour(key, crossing, cross_speed_mps, bparams: BeliefParams, env_params: EnvParams):
    """One step of the behavioural Markov chain. Standing -> crossing with rate ``hazard_per_s``, at a
    speed drawn at the onset; crossing -> standing with ``stop_hazard_per_s``; crossing -> the same
    speed the other way (turning back; the speed is signed) with ``turn_hazard_per_s``. Shapes (N,)."""
    u = jax.random.uniform(key, (4, *crossing.shape))  # one draw for the four events: less to compile
    p = lambda rate: -jnp.expm1(-rate * env_params.dt_s)
    onset = ~crossing & (u[0] < p(bparams.hazard_per_s))
    stop = crossing & (u[1] < p(bparams.stop_hazard_per_s))
    turn = crossing & ~stop & (u[2] < p(bparams.turn_hazard_per_s))
    new_speed = speed_from_uniform(u[3], bparams)
    speed = jnp.where(onset, new_speed, jnp.where(turn, -cross_speed_mps, cross_speed_mps))
    crossing = (crossing | onset) & ~stop
    # a standing particle keeps the (positive) speed it would cross at: the planner imagines its onset
    return crossing, jnp.where(crossing, speed, jnp.abs(speed))


def predict(key, belief: Belief, env_params: EnvParams, bparams: BeliefParams) -> Belief:
    """Prior belief: sample behaviour transitions, Kalman-predict every particle; weights carried over."""
    crossing, speed = sample_behaviour(key, belief.crossing, belief.cross_speed_mps, bparams, env_params)
    F, B, Q = transition_matrices(bparams, env_params)
    u = target_speed(crossing, speed)[:, None] * B  # (N, 4)
    mean, cov = jax.vmap(kalman_predict, in_axes=(0, 0, None, 0, None))(belief.mean, belief.cov, F, u, Q)
    return belief._replace(mean=mean, cov=cov, crossing=crossing, cross_speed_mps=speed)


def predicted_observation(belief: Belief, ego_xy_m, env_params: EnvParams):
    """(o_p, o_r), each (N,) bool: o_p = z & f_v(ego, mean position); o_r = f_v(mean) | f_v(anchor)."""
    vis_mean = scenario.visible(ego_xy_m, belief.mean[:, :2], env_params)
    vis_anchor = scenario.visible(ego_xy_m, belief.anchor[:, :2], env_params)
    return (belief.z > 0.5) & vis_mean, vis_mean | vis_anchor


def conditional_reset(belief: Belief, o_p_obs, o_r, bparams: BeliefParams):
    """Paper eq. (3): where o_p = 0 was observed and o_r = 0, kinematics return to the anchor (mean,
    the anchor covariance, standing). Returns (belief, reset mask (N,))."""
    if not bparams.use_conditional_reset:
        return belief, jnp.zeros_like(o_r)
    u = ~o_p_obs & ~o_r
    return belief._replace(
        mean=jnp.where(u[:, None], belief.anchor, belief.mean),
        cov=jnp.where(u[:, None, None], anchor_cov(bparams), belief.cov),
        crossing=belief.crossing & ~u,
    ), u


def detection_probability(in_view, bparams: BeliefParams):
    """p_D(x) (...,): ``p_detect`` where the pedestrian would be in view, ``p_detect_hidden`` in the truck's
    shadow (visibility-informed, as Stone Soup's ``VisibilityInformedBernoulliParticleUpdater``)."""
    return jnp.where(in_view, bparams.p_detect, bparams.p_detect_hidden)


def log_clutter_intensity(bparams: BeliefParams):
    """log kappa (scalar): Poisson rate of false detections per step times their density, uniform over
    ``clutter_area_m2``; floored (no clutter: a detection is never clutter, but stays finite)."""
    return _log(bparams.clutter_rate_per_step / bparams.clutter_area_m2)


def _log(x):
    """log with a floor at 1e-30: a probability of 0 (p_D in the shadow, no clutter) stays finite."""
    return jnp.maximum(jnp.log(x), _LOG_FLOOR)


_LOG_FLOOR = -69.0  # log(1e-30)


def _collision_log_lik(pred_collision, o_c, bparams: BeliefParams):
    return jnp.where(pred_collision == o_c, jnp.log1p(-bparams.collision_obs_error), jnp.log(bparams.collision_obs_error))


def _collides(ped_xy_m, ego_xy_m, env_params: EnvParams):
    d = geometry.point_box_distance(ped_xy_m, ego_xy_m, scenario.ego_size(env_params))
    return d < env_params.collision_dist_m


class Obs(NamedTuple):
    """The parts of the world's observation vector (10,) the filter uses."""

    ego_xy_m: jax.Array  # (2,)
    o_p: jax.Array  # bool
    ped_xy_m: jax.Array  # (2,) measured position (meaningless when not o_p)
    o_c: jax.Array  # bool


def split_obs(obs) -> Obs:
    obs = jnp.asarray(obs, jnp.float32)
    return Obs(obs[0:2], obs[6] > 0.5, obs[7:9], obs[9] > 0.5)


def _births(u, y, bparams: BeliefParams):
    """Particles born at the measurement y (2,), one per U(0, 1) draw in u (n_b,): z=1, anchor there,
    every other one crossing (at a speed from u)."""
    n_b = u.shape[0]
    pos_var = bparams.meas_std_m**2
    cov = jnp.diag(jnp.stack([pos_var, pos_var, bparams.init_vel_std_mps**2, bparams.birth_vel_std_mps**2]))
    anchor = jnp.concatenate([y, jnp.zeros(2)]).astype(jnp.float32)
    return Belief(
        log_w=jnp.zeros((n_b,), jnp.float32),
        z=jnp.ones((n_b,), jnp.float32),
        mean=jnp.broadcast_to(anchor, (n_b, 4)),
        cov=jnp.broadcast_to(cov.astype(jnp.float32), (n_b, 4, 4)),
        anchor=jnp.broadcast_to(anchor, (n_b, 4)),
        crossing=jnp.arange(n_b) % 2 == 0,
        cross_speed_mps=speed_from_uniform(u, bparams),
    )


class CorrectionInfo(NamedTuple):
    """Diagnostics of one correction step (scalars)."""

    n_reset: jax.Array  # int: particles the conditional reset sent back to their anchor
    ess: jax.Array  # effective sample size after reweighting, before resampling
    birth_share: jax.Array  # posterior mass given to births (0 without a detection)
    resampled: jax.Array  # bool


def log_likelihood(belief: Belief, o_p_pred, cond: Conditioned, o: Obs, env_params: EnvParams, bparams: BeliefParams):
    """The Bernoulli filter's likelihood for at most one detection (Ristic et al. 2013), log (N,), up to a
    factor common to all particles; and, per particle, P(the detection is its own pedestrian, not clutter) (N,).

    z=1: no detection 1 - p_D(x); a detection kappa (1 - p_D(x)) + p_D(x) N(x; H mean, S).
    z=0: no detection 1; a detection kappa (it is clutter). A detection also weighs P(o_c | s').
    Divided by kappa this is (1 - p_D) + p_D g / kappa: a detection is weighed between "mine" and
    clutter, so no single detection can move the whole belief. ``o_p_pred`` (N,) = z & in view; ``cond``
    the particles conditioned on the detection (``cond.log_lik`` = log N(x; H mean, S)): outside the
    validation gate (``gate_sigma``) g is 0, so a detection no model noise explains never drags a particle's
    kinematics (at the default sensor, a 10-sigma detection is clutter with odds above e^30 anyway)."""
    is_z = belief.z > 0.5
    p_d = detection_probability(o_p_pred, bparams)
    log_kappa = log_clutter_intensity(bparams)
    in_gate = cond.maha <= bparams.gate_sigma**2
    ll_mine = jnp.where(in_gate, _log(p_d) + cond.log_lik, 2.0 * _LOG_FLOOR)
    ll_det_z1 = jnp.logaddexp(_log(1.0 - p_d) + log_kappa, ll_mine)
    pred_coll = is_z & _collides(belief.mean[:, :2], o.ego_xy_m, env_params)
    ll_det = jnp.where(is_z, ll_det_z1, log_kappa) + _collision_log_lik(pred_coll, o.o_c, bparams)
    ll_none = jnp.where(is_z, _log(1.0 - p_d), 0.0)
    return jnp.where(o.o_p, ll_det, ll_none), jnp.where(in_gate, jnp.exp(ll_mine - ll_det_z1), 0.0)


def kalman_update(belief: Belief, mean_c, cov_c, own):
    """The particles in ``own`` (N,) bool take their conditioned moments mean_c (N, 4), cov_c (N, 4, 4)."""
    return belief._replace(
        mean=jnp.where(own[:, None], mean_c, belief.mean),
        cov=jnp.where(own[:, None, None], cov_c, belief.cov),
    )


def normalise(belief: Belief, ll):
    """Weights times the likelihood ll (N,), normalised: (belief, log evidence log sum_n w_n P(o | s'_n))."""
    log_w = belief.log_w + ll
    log_evidence = jax.nn.logsumexp(log_w)
    return belief._replace(log_w=log_w - log_evidence), log_evidence


def birth_log_evidence(o: Obs, env_params: EnvParams, bparams: BeliefParams):
    """log P(o_t, birth) (scalar) in ``log_likelihood``'s units: a pedestrian no particle expected, with prior
    ``birth_prob``, uniform over ``clutter_area_m2`` and detected there with p_D; and whether a birth can
    explain the detection at all (bool: ``birth_prob`` > 0 and p_D > 0 there; with ``p_detect_hidden`` = 0
    a detection from behind the truck is clutter, never a birth)."""
    p_d = detection_probability(scenario.visible(o.ego_xy_m, o.ped_xy_m, env_params), bparams)
    log_birth = (_log(bparams.birth_prob) + _log(p_d) - jnp.log(bparams.clutter_area_m2)
                 + _collision_log_lik(_collides(o.ped_xy_m, o.ego_xy_m, env_params), o.o_c, bparams))  # fmt: skip
    return log_birth, (bparams.birth_prob > 0) & (p_d > 0)


class Birth(NamedTuple):
    """A birth at a detection: its log evidence (``birth_log_evidence``), whether it enters, where (2,)."""

    log_evidence: jax.Array
    use: jax.Array  # () bool
    y_m: jax.Array


def resample(u0, u_birth, belief: Belief, log_own, birth: Birth, bparams: BeliefParams) -> Belief:
    """Systematic resampling of a normalised belief (offset u0); with a birth (``birth.use``, one per draw in
    u_birth (n_b,)) born at the measurement into the last n_b slots (``filtering.indices_with_births``;
    log_own: the evidence of the particles)."""
    n, n_b = belief.log_w.shape[0], u_birth.shape[0]
    idx, log_w = indices_with_births(u0, belief.log_w, n_b, log_own, birth.log_evidence, birth.use)
    res = jax.tree.map(lambda a: a[idx], belief)._replace(log_w=log_w)
    if n_b == 0:
        return res
    born = _births(u_birth, birth.y_m, bparams)._replace(log_w=log_w[n - n_b:])
    return jax.tree.map(lambda a, b: a.at[n - n_b:].set(jnp.where(birth.use, b, a[n - n_b:])), res, born)


def correct(key, belief: Belief, obs, env_params: EnvParams, bparams: BeliefParams) -> Belief:
    """Correction step of a predicted belief with ``obs`` (10,): reset, likelihood, Kalman, resampling."""
    return correct_with_info(key, belief, obs, env_params, bparams)[0]


def correct_with_info(key, belief: Belief, obs, env_params: EnvParams, bparams: BeliefParams):
    """``correct`` and its ``CorrectionInfo``: (Belief, CorrectionInfo)."""
    o = split_obs(obs)
    n, n_b = belief.log_w.shape[0], bparams.n_birth
    u = jax.random.uniform(key, (n + n_b + 1,))  # association (n), births (n_b), resampling offset (1)
    o_p_pred, o_r = predicted_observation(belief, o.ego_xy_m, env_params)
    # a reset particle moves to its anchor, hidden like the position it leaves (o_r = 0): o_p_pred stands
    bel, reset = conditional_reset(belief, o.o_p, o_r, bparams)
    cond = condition_on_position(bel.mean, bel.cov, o.ped_xy_m, observation_matrices(bparams)[1])
    ll, p_own = log_likelihood(bel, o_p_pred, cond, o, env_params, bparams)
    # the z=1 particles that the sampled association (own pedestrian vs clutter) gives the detection to
    bel = kalman_update(bel, cond.mean, cond.cov, o.o_p & (bel.z > 0.5) & (u[:n] < p_own))
    bel, log_own = normalise(bel, ll)
    ess = effective_sample_size(bel.log_w)
    log_birth, can_birth = birth_log_evidence(o, env_params, bparams)
    use_birth = o.o_p & (n_b > 0) & can_birth
    birth_share = jnp.where(use_birth, jnp.exp(log_birth - jnp.logaddexp(log_own, log_birth)), 0.0)
    # systematic resampling at low ESS and whenever births enter
    resampled = (ess < bparams.resample_ess_frac * n) | use_birth
    res = resample(u[-1], u[n:n + n_b], bel, log_own, Birth(log_birth, use_birth, o.ped_xy_m), bparams)
    out = jax.tree.map(lambda r, k: jnp.where(resampled, r, k), res, bel)
    return out, CorrectionInfo(jnp.sum(reset), ess, birth_share, resampled)


def update(key, belief: Belief, obs, env_params: EnvParams, bparams: BeliefParams) -> Belief:
    """One full filter step B_{t-1} -> B_t with obs_t (10,): predict, then correct."""
    return update_with_info(key, belief, obs, env_params, bparams)[0]


def update_with_info(key, belief: Belief, obs, env_params: EnvParams, bparams: BeliefParams):
    """``update`` and the ``CorrectionInfo`` of its correction."""
    k_pred, k_corr = jax.random.split(key)
    return correct_with_info(k_corr, predict(k_pred, belief, env_params, bparams), obs, env_params, bparams)


def presence_probability(belief: Belief):
    """B_t(z_p) = sum_n w_n z_n (scalar), clipped to [0, 1]: the float32 sum can pass 1 by an ulp."""
    return jnp.clip(jnp.sum(jnp.exp(belief.log_w) * belief.z), 0.0, 1.0)


def pedestrian_estimate(belief: Belief):
    """Weighted mean (x, y, vx, vy) (4,) of the z=1 particles (zeros when no z=1 mass)."""
    w = jnp.exp(belief.log_w) * belief.z
    mass = jnp.sum(w)
    return jnp.where(mass > 0, jnp.sum(w[:, None] * belief.mean, axis=0) / jnp.maximum(mass, 1e-30), 0.0)
