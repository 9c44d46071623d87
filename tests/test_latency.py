"""A detection that is latency_s old: the filter tracks the pedestrian as it was when the detection was taken,
seen from where the ego was then, and the planner extrapolates its particles to now (``belief.extrapolate``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.agents import active_inference as ai
from aifdrive.agents import belief as bl
from aifdrive.world.params import EnvParams

ENV = EnvParams()
LAG = 3  # steps: 0.3 s
WALK_MPS = 1.5


def test_extrapolate_moves_each_particle_on_by_its_own_mode():
    rng = np.random.default_rng(0)
    n = 6
    bel = bl.Belief(log_w=jnp.zeros(n), z=jnp.ones(n), mean=jnp.asarray(rng.normal(size=(n, 4)), jnp.float32),
                    cov=jnp.broadcast_to(jnp.eye(4), (n, 4, 4)), anchor=jnp.zeros((n, 4)),
                    crossing=jnp.arange(n) % 2 == 0, cross_speed_mps=jnp.full(n, 2.0))  # fmt: skip
    bp = bl.BeliefParams()
    np.testing.assert_array_equal(np.asarray(bl.extrapolate(bel, 0, bp, ENV).mean), np.asarray(bel.mean))
    want = bel.mean
    for _ in range(LAG):
        want = bl.mean_dynamics(want, bel.crossing, bel.cross_speed_mps, bp, ENV)
    got = jax.jit(bl.extrapolate)(bel, jnp.int32(LAG), bp, ENV)
    np.testing.assert_allclose(np.asarray(got.mean), np.asarray(want), rtol=1e-6, atol=1e-6)
    for field in ("log_w", "z", "cov", "crossing", "cross_speed_mps"):
        np.testing.assert_array_equal(np.asarray(getattr(got, field)), np.asarray(getattr(bel, field)))


def _walker_errors(latency_s: float, act, agent, n_steps=30):
    """The ego stands at its start; a walker crosses the open road 12 m ahead at WALK_MPS, in view, each detection
    LAG steps old. Returns the planner's estimate (the particles' weighted mean, info) minus where the walker is now,
    along its walk [m], over the last 10 steps."""
    params = ai.make_params(ENV, n_policies=8, n_elites=4, n_particles=64, latency_s=latency_s)
    key = jax.random.PRNGKey(0)
    state = agent.init(key, params)
    ego = jnp.array([ENV.ego_x0_m, 0.0])
    walker = lambda t: jnp.array([ENV.ego_x0_m + 12.0, -1.0 + WALK_MPS * ENV.dt_s * max(t, 0)])
    errors = []
    for t in range(n_steps):
        obs = jnp.concatenate([ego, jnp.zeros(4), jnp.ones(1), walker(t - LAG), jnp.zeros(1)]).astype(jnp.float32)
        _, state, info = act(jax.random.fold_in(key, t), state, obs, params)
        w = np.asarray(info["particles_weight"] * info["particles_z"])
        est_y = float(np.sum(w * np.asarray(info["particles_xy"])[:, 1]) / max(w.sum(), 1e-30))
        errors.append(est_y - float(walker(t)[1]))
    return np.asarray(errors[-10:])


@pytest.fixture(scope="module")
def walk():
    agent = ai.make(ENV)
    act = jax.jit(agent.act)
    return lambda latency_s: _walker_errors(latency_s, act, agent)


def test_told_the_latency_the_agent_places_a_walker_where_it_is_now(walk):
    # untold, the estimate lags by the walk of the latency (0.45 m); told, the extrapolation takes that back
    told, untold = walk(LAG * ENV.dt_s), walk(0.0)
    lag_m = LAG * ENV.dt_s * WALK_MPS
    assert np.all(np.abs(told) < 0.15), told
    assert np.all(untold < -0.6 * lag_m), untold


def test_a_latency_longer_than_the_agent_keeps_is_refused():
    with pytest.raises(ValueError, match=r"latency_s must be at most 15 steps of dt_s = 0.05 s \(\[0, 0.75\] s\)"):
        ai.make_params(EnvParams(dt_s=0.05), latency_s=1.0)
