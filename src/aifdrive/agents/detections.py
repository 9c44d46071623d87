"""What the agent reads from its detections besides the filter's update: the sensor's position noise
(``adapt_noise``) and how long the pedestrian has stood in view (``settle``), each a small state carried
from step to step that sets a ``BeliefParams`` field for the step's update.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive.agents.belief import BeliefParams, detection_probability, split_obs
from aifdrive.world import scenario
from aifdrive.world.params import EnvParams


class NoiseTrack(NamedTuple):
    """The sensor's position noise as read from the detections so far (``adapt_noise``)."""

    last_xy_m: jax.Array  # (2, 2) the last two detections in view, newest first
    n_run: jax.Array  # () consecutive steps with a detection in view, capped at 2
    d_window_m: jax.Array  # (W,) the last W values of |y_t - 2 y_t-1 + y_t-2| over such runs, newest first; inf: none yet


def init_noise_track(bparams: BeliefParams) -> NoiseTrack:
    return NoiseTrack(jnp.zeros((2, 2), jnp.float32), jnp.zeros((), jnp.float32),
                      jnp.full((bparams.noise_window,), jnp.inf, jnp.float32))  # fmt: skip


# |y_t - 2 y_t-1 + y_t-2| of a pedestrian at constant velocity is Rayleigh with scale sqrt(6) sigma (each detection's
# noise counted once, twice and once): its median is sqrt(12 ln 2) sigma
_MEDIAN_PER_SIGMA = math.sqrt(12.0 * math.log(2.0))


def seen_in_view(obs, env_params: EnvParams, bparams: BeliefParams):
    """obs (10,) carries a detection where the sensor model could see a pedestrian (() bool); one in the
    truck's shadow is clutter to it where ``p_detect_hidden`` = 0."""
    o = split_obs(obs)
    in_view = scenario.visible(o.ego_xy_m, o.ped_xy_m, env_params)
    return o.o_p & (detection_probability(in_view, bparams) > 0)


def window_median(values):
    """Median of the finite entries of ``values`` (W,) (inf marks an empty slot), inf when there are none."""
    n = jnp.sum(jnp.isfinite(values))
    ordered = jnp.sort(values)
    lo, hi = jnp.maximum((n - 1) // 2, 0), jnp.maximum(n // 2, 0)
    return jnp.where(n > 0, 0.5 * (ordered[lo] + ordered[hi]), jnp.inf)


def _read_std_m(d_window_m, bparams: BeliefParams):
    """The step's position noise: the larger of the told one and the one the window's median reads (the told one
    while the window is empty)."""
    read_m = jnp.nan_to_num(window_median(d_window_m), posinf=0.0) / _MEDIAN_PER_SIGMA
    return jnp.maximum(bparams.meas_std_m, read_m)


def adapt_noise(track: NoiseTrack, obs, env_params: EnvParams, bparams: BeliefParams):
    """Read the sensor's position noise from the detections: the median of the last ``noise_window`` second
    differences of consecutive detections in view, a statistic that the pedestrian's (near constant) velocity
    leaves out; one beyond the validation gate (``gate_sigma`` of its std at the noise read so far) is a
    phantom's and is left out too. Returns (NoiseTrack, BeliefParams whose ``meas_std_m``
    is the larger of the told one and the read one); with ``noise_window`` = 0 the told one."""
    if bparams.noise_window == 0:
        return track, bparams
    y = split_obs(obs).ped_xy_m
    seen = seen_in_view(obs, env_params, bparams)
    d_m = jnp.linalg.norm(y - 2.0 * track.last_xy_m[0] + track.last_xy_m[1])
    # the validation gate (gate_sigma) on the second difference, whose std is sqrt(6) sigma: a jump beyond it is
    # a phantom's, not the sensor's noise
    valid = seen & (track.n_run >= 2) & (d_m <= bparams.gate_sigma * math.sqrt(6.0) * _read_std_m(track.d_window_m, bparams))
    window = jnp.where(valid, jnp.concatenate([d_m[None], track.d_window_m[:-1]]), track.d_window_m)
    track = NoiseTrack(
        last_xy_m=jnp.where(seen, jnp.stack([y, track.last_xy_m[0]]), track.last_xy_m),
        n_run=jnp.where(seen, jnp.minimum(track.n_run + 1.0, 2.0), 0.0),
        d_window_m=window,
    )
    return track, bparams.replace(meas_std_m=_read_std_m(window, bparams))


def settle(still_xy_m, standing_s, obs, env_params: EnvParams, bparams: BeliefParams):
    """How long the pedestrian has been seen standing, and the onset hazard that follows from the standing
    prior (``resume_hazard``; semi-Markov in the time stood). Standing = detected within ``settle_radius_m``,
    or the sensor model's 3 ``meas_std_m`` if wider, of the mean of the detections since the current standing
    began; a detection elsewhere in view starts a new standing. A step without a detection in view (a miss, or
    a detection from the truck's shadow, which the sensor model calls clutter where ``p_detect_hidden`` = 0)
    leaves the count as it is. still_xy_m (2,), standing_s () the previous step's; obs (10,). Returns
    (still_xy_m, standing_s, BeliefParams with the hazard to use); without ``standing_prior`` nothing is
    tracked and the hazard stays ``hazard_per_s``."""
    if not bparams.standing_prior:
        return still_xy_m, standing_s, bparams
    o = split_obs(obs)
    seen = seen_in_view(obs, env_params, bparams)
    radius_m = jnp.maximum(bparams.settle_radius_m, 3.0 * bparams.meas_std_m)
    near = jnp.linalg.norm(o.ped_xy_m - still_xy_m) < radius_m
    n_seen = jnp.round(standing_s / env_params.dt_s) + 1.0  # detections in the running mean still_xy_m
    mean_xy = still_xy_m + (o.ped_xy_m - still_xy_m) / (n_seen + 1.0)
    standing_s = jnp.where(seen, jnp.where(near, standing_s + env_params.dt_s, 0.0), standing_s)
    still_xy_m = jnp.where(seen, jnp.where(near, mean_xy, o.ped_xy_m), still_xy_m)
    hazard = jnp.where(standing_s > 0, resume_hazard(standing_s, bparams), bparams.hazard_per_s)
    return still_xy_m, standing_s, bparams.replace(hazard_per_s=hazard)


def stand_survival(tau_s, bparams: BeliefParams):
    """S(tau) = pi + (1 - pi) Q(k, tau / theta): P(a pedestrian seen standing for tau_s [s] still stands)."""
    q = jax.scipy.special.gammaincc(bparams.stand_shape, jnp.maximum(tau_s, 0.0) / bparams.stand_scale_s)
    return bparams.stay_prob + (1.0 - bparams.stay_prob) * q


def resume_hazard(tau_s, bparams: BeliefParams):
    """h(tau) = (1 - pi) f(tau) / S(tau) [1/s], f the gamma(k, theta) density: the rate at which a pedestrian
    seen standing for tau_s walks on. pi = 0, k = 1 gives the constant 1 / theta (the Markov model)."""
    k, theta = bparams.stand_shape, bparams.stand_scale_s
    tau_s = jnp.maximum(tau_s, 1e-3)  # f(0) is 0 or infinite for k != 1
    x = tau_s / theta
    log_f = (k - 1.0) * jnp.log(x) - x - jax.scipy.special.gammaln(k) - jnp.log(theta)
    s = stand_survival(tau_s, bparams)
    # with pi = 0, S and f both underflow far into the tail, where the gamma's hazard is 1 / theta
    lives = s > 1e-30
    return jnp.where(lives, (1.0 - bparams.stay_prob) * jnp.exp(log_f) / jnp.where(lives, s, 1.0), 1.0 / theta)


def settled(standing_s, bparams: BeliefParams):
    """The pedestrian has settled: seen standing so long that, by the standing prior, it walks on within
    ``settled_within_s`` with probability under ``settled_prob`` (never without ``standing_prior``)."""
    if not bparams.standing_prior:
        return jnp.zeros(jnp.shape(standing_s), bool)
    s_now = stand_survival(standing_s, bparams)
    p_walk = (s_now - stand_survival(standing_s + bparams.settled_within_s, bparams)) / s_now
    return (standing_s > 0) & (p_walk < bparams.settled_prob)


