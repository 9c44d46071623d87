"""Hypothesis Injection (paper 3.5.1): what-if pedestrian maneuvers for the planner's rollouts only.

A share ``rho_h`` of the planning particles is assigned an abnormal maneuver — Surge (dart across at
``surge_speed_mps``), Reverse (turn back: the lateral velocity flips), Freeze (stop where it is) —
starting now (``onset_window_s = 0``: "what if it darts out right now?", re-asked at every planning
step) or at an onset drawn uniformly over a window. The other particles follow the belief's transition
model, except that a standing hypothesis starts to cross after an exponential waiting time with its own
rate ``rollout_hazard_per_s`` (the filter's ``hazard_per_s`` says "it may have started while unseen" and
drives the belief's decay without the reset; in a rollout the same rate would send every standing
pedestrian across within the horizon, leaving the worst case to the injected maneuvers).
Only the planner's temporary copy B'_t is touched: the belief is never modified here.

Pedestrian rollouts do not depend on the ego's candidate policy, so they are drawn once per planning
step and shared by all M candidates and K CEM iterations.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive import config
from aifdrive.agents import belief as belief_lib
from aifdrive.config import ranged
from aifdrive.world.params import EnvParams

NORMAL, SURGE, REVERSE, FREEZE = range(4)
MANEUVERS = ("normal", "surge", "reverse", "freeze")


@dataclass(frozen=True)
class HypothesisParams:
    rho_h: float = ranged(0.3, 0.0, 1.0, doc="share of planning particles given an abnormal maneuver")
    surge_speed_mps: float = ranged(8.0, 0.0, 20.0, doc="the fastest pedestrian the agent imagines")
    p_surge: float = ranged(1 / 3, 0.0, 1.0, doc="share of injected maneuvers that are Surge (rest split Reverse/Freeze)")
    reverse_speed_mps: float = ranged(2.0, 0.0, 20.0, doc="speed of a Reverse when the particle stands still")
    runner_speed_mps: float = ranged(3.0, 0.0, 20.0,
                                     doc="a pedestrian in view crossing faster than this (the belief's mean) runs and does "
                                         "not turn back: its particles' Reverse freezes instead; 0: every one may")
    returner_speed_mps: float = ranged(1.0, 0.0, 20.0,
                                       doc="a pedestrian in view walking back towards the truck's kerb faster than this (the "
                                           "belief's mean) does not set out again: its particles' Reverse freezes; "
                                           "0: every one may")
    rollout_hazard_per_s: float = ranged(0.05, 0.0, 100.0,
                                         doc="rate at which a standing normal particle starts to cross in a rollout")
    settled_rollout_factor: float = ranged(0.1, 0.0, 1.0,
                                           doc="rollout_hazard_per_s is multiplied by this once the pedestrian has "
                                               "settled (detections.settled)")
    standing_rollout_stands: bool = ranged(True, static=True,
                                           doc="True: a normal standing particle's rollout relaxes to rest until its "
                                               "onset (the filter's own standing model); False: it holds its filtered "
                                               "velocity")
    onset_window_s: float = ranged(0.0, 0.0, 100.0, doc="maneuver onset ~ U(0, window); 0: it starts now")
    moving_speed_mps: float = ranged(0.5, 0.0, 20.0, doc="a particle faster than this (laterally) is moving: it surges along its motion")
    seen_standing_surge: bool = ranged(False, static=True,
                                       doc="True: a standing particle the ego sees now may also dart out now (else it freezes)")
    surge_until_settled: bool = ranged(True, static=True,
                                       doc="True: a standing particle in view may still dart out now until the "
                                           "pedestrian has settled (detections.settled); then its Surge freezes")
    settled_reverse: bool = ranged(False, static=True,
                                   doc="True: a settled pedestrian (detections.settled) in view may still walk back now "
                                       "(else the Reverse of its standing particles in view freezes)")
    use_hypothesis_injection: bool = ranged(True, static=True)

    def __post_init__(self):
        if config.is_concrete(self):
            config.check_ranges(self)


config.register(HypothesisParams)


def inject(key, n: int, hp: HypothesisParams):
    """Maneuver per particle (N,) int and its onset time [s] (N,). Exactly round(rho_h N) particles,
    chosen at random, get an abnormal maneuver; its kind is Surge with p_surge, else Reverse or Freeze."""
    k_pick, k_kind, k_rev, k_onset = jax.random.split(key, 4)
    n_inj = jnp.round(hp.rho_h * n) if hp.use_hypothesis_injection else 0
    chosen = jnp.argsort(jax.random.uniform(k_pick, (n,))) < n_inj
    surge = jax.random.uniform(k_kind, (n,)) < hp.p_surge
    kind = jnp.where(surge, SURGE, jnp.where(jax.random.bernoulli(k_rev, 0.5, (n,)), REVERSE, FREEZE))
    maneuver = jnp.where(chosen, kind, NORMAL)
    onset_s = jax.random.uniform(k_onset, (n,), maxval=hp.onset_window_s)
    return maneuver.astype(jnp.int32), onset_s


def standing_in_view(vy_mps, seen_now, hp: HypothesisParams):
    """(N,) bool: the particle is in the ego's view now and not moving (|v_y| <= ``moving_speed_mps``)."""
    return seen_now & (jnp.abs(vy_mps) <= hp.moving_speed_mps)


def surge_speed(vy_mps, seen_now, hp: HypothesisParams, settled=True):
    """Lateral speed of a Surge, (N,). A moving particle speeds up along its motion (a deceptive walker
    breaking into a run); a standing one out of view darts out across the road (the occluded pedestrian).
    A standing one in view freezes instead (unless ``seen_standing_surge``): imagined darting out *now*,
    again at every step, it is a threat the ego can never outwait, and the agent would wait forever beside
    any pedestrian that stands at the kerb or in the road."""
    moving = jnp.abs(vy_mps) > hp.moving_speed_mps
    dart = jnp.where(moving, jnp.sign(vy_mps), 1.0) * hp.surge_speed_mps
    frozen = standing_in_view(vy_mps, seen_now, hp) & (not hp.seen_standing_surge)
    if hp.surge_until_settled:
        frozen = frozen & settled
    return jnp.where(frozen, 0.0, dart)


class Imagined(NamedTuple):
    """What the planner imagines of each planning particle, and what it knows of it now."""

    maneuver: jax.Array  # (N,) int: NORMAL, SURGE, REVERSE or FREEZE (``inject``)
    onset_s: jax.Array  # (N,) when the maneuver starts
    seen_now: jax.Array  # (N,) bool: the particle's position is in the ego's view now
    settled: jax.Array  # () bool: the pedestrian has settled (``detections.settled``)


class Speeds(NamedTuple):
    """Each particle's lateral target speeds over a rollout [m/s], (N,) each (``maneuver_speeds``)."""

    maneuver: jax.Array
    onset_s: jax.Array
    wait_s: jax.Array  # a normal standing particle starts to cross after this
    before_mps: jax.Array  # a normal particle's speed before then
    after_mps: jax.Array  # and after
    now_mps: jax.Array  # the filtered speed now (an injected particle's until its onset)
    surge_mps: jax.Array
    reverse_mps: jax.Array


def maneuver_speeds(key, belief: belief_lib.Belief, imagined: Imagined, hp: HypothesisParams) -> Speeds:
    """The lateral speeds of every planning particle's rollout (``rollout_particles``).

    Normal particles keep their filtered lateral velocity; a standing one starts crossing after an
    Exp(rollout_hazard) waiting time (one draw per planning step; the hazard times ``settled_rollout_factor``
    once the pedestrian has settled); injected ones switch to their maneuver at their onset (a Reverse at the
    particle's own speed; a pedestrian seen running, faster than ``runner_speed_mps``, does not
    turn back, and one seen walking back faster than ``returner_speed_mps`` does not set out again: the Reverse
    of its particles in view freezes; so does a settled one's standing in view unless ``settled_reverse``)."""
    n, seen_now, settled = belief.mean.shape[0], imagined.seen_now, imagined.settled
    hazard = hp.rollout_hazard_per_s * jnp.where(settled, hp.settled_rollout_factor, 1.0)
    wait_s = jax.random.exponential(key, (n,)) / jnp.maximum(hazard, 1e-9)
    vy_now = belief.mean[:, 3]
    surge = surge_speed(vy_now, seen_now, hp, settled)
    rev_speed = -jnp.where(jnp.abs(vy_now) > 0.1, vy_now, hp.reverse_speed_mps * jnp.ones_like(vy_now))
    # who runs across is committed to it: a pedestrian seen running (the belief's mean crossing speed, not each
    # particle's, so that a walker's faster particles keep their Reverse) does not turn round now; nor does one
    # seen walking back to the kerb (faster than a hesitant step back) set out again
    mean_vy = belief_lib.pedestrian_estimate(belief)[3]
    running = jnp.abs(mean_vy) > hp.runner_speed_mps
    frozen = seen_now & (hp.runner_speed_mps > 0) & running
    frozen = frozen | (seen_now & (hp.returner_speed_mps > 0) & (mean_vy < -hp.returner_speed_mps))
    if not hp.settled_reverse:
        frozen = frozen | (settled & standing_in_view(vy_now, seen_now, hp))
    rev_speed = jnp.where(frozen, 0.0, rev_speed)
    # normal: hold the filtered lateral velocity (constant velocity), until the rollout hazard makes a standing
    # particle start to cross at its crossing speed. The filter's "has just started" flags are not used here: it
    # spawns them at its hazard every step, and until they show motion they would send a fifth of the particles
    # of any standing pedestrian across the lane.
    before = jnp.where(~belief.crossing, 0.0, vy_now) if hp.standing_rollout_stands else vy_now
    return Speeds(imagined.maneuver, imagined.onset_s, wait_s, before, jnp.abs(belief.cross_speed_mps), vy_now, surge,
                  rev_speed)  # fmt: skip


def rollout_particles(belief: belief_lib.Belief, speeds: Speeds, horizon: int, bparams, env: EnvParams):
    """Mean trajectories of every planning particle at the lateral ``speeds`` (``maneuver_speeds``), under the
    filter's mean dynamics. Returns positions (N, T, 2) at steps 1..T."""
    n = belief.mean.shape[0]
    maneuver = speeds.maneuver

    def body(mean, k):
        t_s = (k + 1) * env.dt_s
        started = t_s >= speeds.onset_s
        normal_speed = jnp.where(t_s >= speeds.wait_s, speeds.after_mps, speeds.before_mps)
        held = jnp.where(started, 0.0, speeds.now_mps)  # freeze after onset, hold before
        speed = jnp.select(
            [maneuver == NORMAL, ~started, maneuver == SURGE, maneuver == REVERSE],
            [normal_speed, speeds.now_mps, speeds.surge_mps, speeds.reverse_mps],
            held,
        )
        mean = belief_lib.mean_dynamics(mean, jnp.ones((n,), bool), speed, bparams, env)
        return mean, mean[:, :2]

    _, pos = jax.lax.scan(body, belief.mean, jnp.arange(horizon))
    return jnp.swapaxes(pos, 0, 1)
