"""Fuzz of the belief filter: random beliefs, observations, ego poses and filter noise, fed in batches
to one jitted, vmapped ``update``; after every update the invariants below must hold.

A case is a random belief (N particles: positions over the road, inside the truck, exactly on its edges
and corners, far away; velocities up to +-V_IN_MPS; random SPD covariances from millimetres to
metres; degenerate weights) stepped through STEPS updates with random observations (detection or not,
measurements near a particle, far from all, on the truck's edges, inside it; collision flags), ego poses
(anywhere on the road, some inside the truck) and filter parameters (meas_std_m up to its bound 10 m,
process noise up to 30 m/s^2, p_detect up to 1, p_detect_hidden, clutter rate (0 included) and area,
birth_prob from their ranges).

Invariants (the tolerances are float32's):
- weights finite, normalised: every log w finite, |logsumexp(log w)| <= LSE_TOL;
- B_t(z_p) (``presence_probability``, what the agent reports) in [0, 1] exactly;
- covariances symmetric (|P - P^T| <= SYM_TOL max|P|) and positive definite (Cholesky finite, the
  smallest eigenvalue > 0);
- state bounds. The filter has no explicit box, so "in bounds" means: every field finite, z in {0, 1},
  |cross speed| <= cross_speed_hi_mps, and positions (means and anchors) within the box the
  observation space declares (|x|, |y| <= 1e3 m) and velocities within its |v| <= 100 m/s, given inputs
  drawn inside |x|, |y| <= 500 m and |v| <= V_IN_MPS.
"""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.agents import belief as bl
from aifdrive.world import scenario
from aifdrive.world.params import make_params

ENV = make_params("none")
BP = bl.BeliefParams(n_particles=32)
BATCH = 200  # cases per compiled call
STEPS = 10  # chained updates per case
V_IN_MPS = 50.0
POS_BOUND_M, VEL_BOUND_MPS = 1e3, 100.0  # the Gymnasium observation space's box
LSE_TOL, SYM_TOL = 1e-4, 1e-6
FAR_M = 500.0


class Draws:
    """U(0, 1) numbers handed out in order from one draw (few random ops: they dominate CPU compile time)."""

    def __init__(self, key, size: int):
        self.u, self.i = jax.random.uniform(key, (size,)), 0

    def __call__(self, shape=(), lo=0.0, hi=1.0):
        n = math.prod(shape)
        out = self.u[self.i:self.i + n].reshape(shape)
        self.i += n
        assert self.i <= self.u.shape[0], "Draws: size too small"
        return lo + out * (hi - lo)

    def log(self, shape, lo, hi):
        return jnp.exp(self(shape, math.log(lo), math.log(hi)))

    def pick(self, shape, n: int):
        return jnp.minimum(jnp.floor(self(shape) * n).astype(jnp.int32), n - 1)


def _points(d: Draws, n: int):
    """(n, 2) positions: a mix of road, inside the truck, on its edges, on its corners, far away."""
    c, s = scenario.occluder(ENV)
    lo, hi = c - 0.5 * s, c + 0.5 * s
    road = jnp.stack([d((n,), -60.0, 80.0), d((n,), -12.0, 12.0)], -1)
    inside = lo + d((n, 2)) * (hi - lo)
    # on an edge: one coordinate pinned to a face, the other anywhere along it
    face = d.pick((n,), 4)
    edge = jnp.where((face % 2 == 0)[:, None], jnp.stack([jnp.where(face < 2, lo[0], hi[0]), inside[:, 1]], -1),
                     jnp.stack([inside[:, 0], jnp.where(face < 2, lo[1], hi[1])], -1))
    corner = jnp.stack([jnp.where(face % 2 == 0, lo[0], hi[0]), jnp.where(face < 2, lo[1], hi[1])], -1)
    far = d((n, 2), -FAR_M, FAR_M)
    pick = d.pick((n,), 5)
    return jnp.select([pick[:, None] == i for i in range(5)], [road, inside, edge, corner, far])


def random_params(key):
    """BeliefParams with random noise and model probabilities, within their ranges (N fixed: static)."""
    d = Draws(key, 16)
    p_detect = jnp.where(d() < 0.2, 1.0, d((), 0.5, 1.0))
    return BP.replace(
        meas_std_m=d.log((), 1e-2, 10.0),
        accel_noise_std_mps2=d.log((), 1e-3, 30.0),
        lon_accel_noise_std_mps2=d.log((), 1e-3, 30.0),
        p_detect=p_detect,
        p_detect_hidden=jnp.where(d() < 0.5, 0.0, p_detect * d.log((), 1e-4, 1.0)),
        clutter_rate_per_step=jnp.where(d() < 0.2, 0.0, d.log((), 1e-4, 5.0)),
        clutter_area_m2=d.log((), 1.0, 1e5),
        birth_prob=jnp.where(d() < 0.2, 0.0, d.log((), 1e-4, 0.5)),
    )


def random_belief(key, bp: bl.BeliefParams) -> bl.Belief:
    """A belief that satisfies the invariants, with extreme but legal contents."""
    n = BP.n_particles
    d = Draws(key, 64 * n + 4)
    log_w = (d((n,)) - 0.5) * d.log((), 1e-2, 100.0)  # from near-uniform to one particle holding all
    pos = _points(d, n)
    vel = d((n, 2), -V_IN_MPS, V_IN_MPS)
    std = jnp.concatenate([d.log((n, 2), 0.05, 10.0), d.log((n, 2), 0.05, 20.0)], -1)
    a = d((n, 4, 4), -1.0, 1.0)
    corr = a @ jnp.swapaxes(a, -1, -2) + jnp.eye(4)  # condition number <= 17
    s = jnp.sqrt(jnp.diagonal(corr, axis1=-2, axis2=-1))
    crossing = d((n,)) < 0.5
    speed = d((n,), -1.0, 1.0) * bp.cross_speed_hi_mps
    return bl.Belief(
        log_w=log_w - jax.nn.logsumexp(log_w),
        z=(d((n,)) < d()).astype(jnp.float32),
        mean=jnp.concatenate([pos, vel], -1),
        cov=std[:, :, None] * (corr / (s[:, :, None] * s[:, None, :])) * std[:, None, :],
        anchor=jnp.concatenate([_points(d, n), jnp.zeros((n, 2))], -1),
        crossing=crossing,
        cross_speed_mps=jnp.where(crossing, speed, jnp.abs(speed)),
    )


def random_obs(key, belief: bl.Belief):
    """obs (10,): ego anywhere on the road (some inside the truck), a detection or none, its position
    near a particle, far from all, on the truck's edges or inside it, and a collision flag."""
    d = Draws(key, 32)
    road_ego = jnp.stack([d((), -60.0, 60.0), d((), -2.0, 6.0)])
    ego = jnp.where(d() < 0.1, _points(d, 1)[0], road_ego)
    near = belief.mean[d.pick((), belief.mean.shape[0]), :2] + d((2,), -2.0, 2.0)
    meas = jnp.where(d() < 0.3, near, _points(d, 1)[0])
    o_p, o_c = d() < 0.5, d() < 0.1
    flags = jnp.stack([o_p, o_c]).astype(jnp.float32)
    return jnp.concatenate([ego, jnp.zeros(4), flags[:1], jnp.where(o_p, meas, 0.0), flags[1:]])


def violations(belief: bl.Belief, bp: bl.BeliefParams):
    """Each invariant's verdict for one belief: a dict of bools, True = broken (scalars)."""
    cov = belief.cov
    scale = jnp.maximum(jnp.abs(cov).max(axis=(-1, -2)), 1e-30)
    sym_cov = 0.5 * (cov + jnp.swapaxes(cov, -1, -2))
    chol = jnp.linalg.cholesky(sym_cov)
    b = bl.presence_probability(belief)
    pos = jnp.concatenate([belief.mean[:, :2], belief.anchor[:, :2]])
    fields = jax.tree.leaves(belief)
    return {
        "weights_not_finite": ~jnp.all(jnp.isfinite(belief.log_w)),
        "weights_not_normalised": ~(jnp.abs(jax.nn.logsumexp(belief.log_w)) <= LSE_TOL),
        "presence_outside_0_1": ~((b >= 0.0) & (b <= 1.0)),
        "cov_not_symmetric": ~jnp.all(jnp.abs(cov - jnp.swapaxes(cov, -1, -2)).max(axis=(-1, -2)) <= SYM_TOL * scale),
        "cov_not_pd": ~(jnp.all(jnp.isfinite(chol)) & jnp.all(jnp.linalg.eigvalsh(sym_cov) > 0.0)),
        "not_finite": ~jnp.all(jnp.stack([jnp.all(jnp.isfinite(jnp.asarray(f, jnp.float32))) for f in fields])),
        "z_not_binary": ~jnp.all((belief.z == 0.0) | (belief.z == 1.0)),
        "position_out_of_box": ~jnp.all(jnp.abs(pos) <= POS_BOUND_M),
        "velocity_out_of_box": ~jnp.all(jnp.abs(belief.mean[:, 2:]) <= VEL_BOUND_MPS),
        "speed_out_of_range": ~jnp.all(jnp.abs(belief.cross_speed_mps) <= bp.cross_speed_hi_mps * (1 + 1e-6)),
    }


def _case(key, n_steps: int):
    """One case: a random belief, parameters and n_steps random updates; the violations after each (n_steps,)."""
    k_par, k_bel, k_run = jax.random.split(key, 3)
    bp = random_params(k_par)
    belief = random_belief(k_bel, bp)
    bad0 = violations(belief, bp)  # the generator's own beliefs must be legal

    def body(belief, k):
        k_obs, k_upd = jax.random.split(k)
        belief = bl.update(k_upd, belief, random_obs(k_obs, belief), ENV, bp)
        return belief, violations(belief, bp)

    _, bad = jax.lax.scan(body, belief, jax.random.split(k_run, n_steps))
    return bad0, bad


@pytest.fixture(scope="module")
def fuzz():
    """The compiled batch: key -> violations of BATCH cases x STEPS updates; compiled once per module."""
    f = jax.jit(jax.vmap(lambda k: _case(k, STEPS)))

    def run(seed: int, n_updates: int):
        t0 = time.perf_counter()
        counts, tried = {}, 0
        for i in range(math.ceil(n_updates / (BATCH * STEPS))):
            bad0, bad = jax.device_get(f(jax.random.split(jax.random.PRNGKey(seed + i), BATCH)))
            assert not any(np.any(v) for v in bad0.values()), {k: int(np.sum(v)) for k, v in bad0.items()}
            tried += BATCH * STEPS
            for name, v in bad.items():
                counts[name] = counts.get(name, 0) + int(np.sum(v))
        return tried, counts, time.perf_counter() - t0

    return run


def _report(label, tried, counts, wall_s):
    failures = sum(counts.values())
    print(f"\n{label}: {tried} updates, {failures} invariant failures, {wall_s:.1f} s; " +
          ", ".join(f"{k}={v}" for k, v in counts.items() if v))  # fmt: skip
    assert failures == 0, {k: v for k, v in counts.items() if v}


def test_invariants_hold_after_2000_random_updates(fuzz):
    _report("fuzz", *fuzz(0, 2_000))


@pytest.mark.slow
def test_invariants_hold_after_100000_random_updates(fuzz):
    _report("fuzz (slow)", *fuzz(1_000, 100_000))
