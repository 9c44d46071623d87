"""The belief's presence update is the Bernoulli filter's (Ristic, Vo, Vo and Farina 2013) for at most one
detection: on a detection step against Stone Soup's ``BernoulliParticleUpdater`` (same particles, weights,
visibility-informed p_D, clutter and noise), on a step without one against the closed form (Stone Soup
skips the update on an empty scan). Also: a phantom in the truck's shadow leaves the belief and the driver
as they were."""

from __future__ import annotations

import datetime

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.agents import belief as bl
from aifdrive.agents import filtering
from aifdrive.world import scenario
from aifdrive.world.params import make_params

stonesoup = pytest.importorskip("stonesoup")
from stonesoup.models.measurement.linear import LinearGaussian  # noqa: E402
from stonesoup.types.array import StateVectors  # noqa: E402
from stonesoup.types.detection import Detection  # noqa: E402
from stonesoup.types.hypothesis import SingleHypothesis  # noqa: E402
from stonesoup.types.multihypothesis import MultipleHypothesis  # noqa: E402
from stonesoup.types.state import BernoulliParticleState  # noqa: E402
from stonesoup.updater.particle import BernoulliParticleUpdater  # noqa: E402

ENV = make_params("none")
EGO = (-6.0, 0.0)  # part of the hiding region is in view from here, part in the truck's shadow
N = 64
# no resampling, no births: the weights after ``correct`` are the update's alone
BP = bl.BeliefParams(n_particles=N, birth_fraction=0.0, resample_ess_frac=0.0, meas_std_m=0.3, p_detect=0.85,
                     p_detect_hidden=0.05, clutter_rate_per_step=0.2, clutter_area_m2=300.0)  # fmt: skip
CORRECT = jax.jit(bl.correct)


def _belief(seed: int) -> bl.Belief:
    """N particles around the truck's far end (some in view from EGO, some hidden), random weights and z,
    covariances tiny: each particle is a point, as Stone Soup's particles are."""
    rng = np.random.default_rng(seed)
    c, s = scenario.occluder(ENV)
    xy = np.stack([rng.uniform(c[0] + 0.5 * s[0] - 1.0, c[0] + 0.5 * s[0] + 6.0, N), rng.uniform(c[1] - 0.5 * s[1], 1.5, N)], -1)
    mean = np.concatenate([xy, rng.normal(0, 1.0, (N, 2))], -1).astype(np.float32)
    log_w = rng.normal(0, 1.0, N).astype(np.float32)
    z = (rng.uniform(size=N) < 0.7).astype(np.float32)
    return bl.Belief(log_w=jnp.asarray(log_w - jax.nn.logsumexp(log_w)), z=jnp.asarray(z), mean=jnp.asarray(mean),
                     cov=jnp.broadcast_to(1e-9 * jnp.eye(4), (N, 4, 4)), anchor=jnp.asarray(mean),
                     crossing=jnp.zeros(N, bool), cross_speed_mps=jnp.ones(N))  # fmt: skip


def _obs(seen: bool, xy=(0.0, 0.0)):
    return jnp.array([*EGO, 10.0, 0, 0, 0, float(seen), *xy, 0.0], jnp.float32)


def _p_detect(b: bl.Belief):
    in_view = scenario.visible(jnp.array(EGO), b.mean[:, :2], ENV)
    return np.asarray(bl.detection_probability(in_view, BP), np.float64)


class _Visibility(BernoulliParticleUpdater):
    """Stone Soup's Bernoulli updater with our visibility-informed p_D per particle (what its
    ``VisibilityInformedBernoulliParticleUpdater`` does with a sensor's ``is_detectable``)."""

    log_p_detect: np.ndarray = None

    def get_log_detection_probability(self, prediction):
        return self.log_p_detect


def _stone_soup(b: bl.Belief, y):
    """(existence probability, target-particle weights) after Stone Soup's update with detection y (2,)."""
    target = np.asarray(b.z) > 0.5
    w = np.exp(np.asarray(b.log_w, np.float64))
    r = w[target].sum()
    t = datetime.datetime(2026, 1, 1)
    model = LinearGaussian(ndim_state=4, mapping=(0, 1), noise_covar=np.eye(2) * BP.meas_std_m**2)
    state = BernoulliParticleState(StateVectors(np.asarray(b.mean, np.float64)[target].T), log_weight=np.log(w[target] / r),
                                   existence_probability=r, timestamp=t)  # fmt: skip
    updater = _Visibility(measurement_model=model, clutter_rate=BP.clutter_rate_per_step,
                          clutter_distribution=1.0 / BP.clutter_area_m2, resampler=None)  # fmt: skip
    updater.log_p_detect = np.log(_p_detect(b)[target])
    det = Detection(np.asarray(y, np.float64).reshape(2, 1), timestamp=t, measurement_model=model)
    out = updater.update(MultipleHypothesis([SingleHypothesis(state, det)]))
    return float(out.existence_probability), np.exp(np.asarray(out.log_weight, np.float64))


@pytest.mark.parametrize("seed", range(4))
def test_detection_update_matches_stone_soups_bernoulli_particle_updater(seed):
    b = _belief(seed)
    target = np.asarray(b.z) > 0.5
    # the detection near a particle in view, near a hidden one, or far from every one
    pick = [np.flatnonzero(target & (_p_detect(b) > 0.5))[0], np.flatnonzero(target & (_p_detect(b) < 0.5))[0]]
    ys = [np.asarray(b.mean[pick[0], :2]) + 0.2, np.asarray(b.mean[pick[1], :2]) - 0.1, np.array([30.0, 2.0])]
    y = ys[seed % 3]
    out = CORRECT(jax.random.PRNGKey(seed), b, _obs(True, tuple(y.tolist())), ENV, BP)
    w = np.exp(np.asarray(out.log_w, np.float64))
    r_ss, w_ss = _stone_soup(b, y)
    r = float(bl.presence_probability(out))
    np.testing.assert_allclose(r, r_ss, atol=1e-6)
    np.testing.assert_allclose(w[target] / w[target].sum(), w_ss, atol=1e-6)
    # the z=0 particles keep their proportions: a detection is clutter to every one of them alike
    w0 = np.exp(np.asarray(b.log_w, np.float64))[~target]
    np.testing.assert_allclose(w[~target] / w[~target].sum(), w0 / w0.sum(), atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_no_detection_update_is_the_closed_form(seed):
    # r' = r (1 - I1) / (1 - r I1), I1 = sum_target s(x) p_D(x); the spatial density times 1 - p_D(x)
    b = _belief(seed)
    bp = BP.replace(use_conditional_reset=False)  # a reset moves particles, never weights; keep them for p_D
    target = np.asarray(b.z) > 0.5
    w = np.exp(np.asarray(b.log_w, np.float64))
    r = w[target].sum()
    s = w[target] / r
    p_d = _p_detect(b)[target]
    i1 = np.sum(s * p_d)
    out = CORRECT(jax.random.PRNGKey(seed), b, _obs(False), ENV, bp)
    w_out = np.exp(np.asarray(out.log_w, np.float64))
    np.testing.assert_allclose(float(bl.presence_probability(out)), r * (1 - i1) / (1 - r * i1), atol=1e-6)
    want = s * (1 - p_d)
    np.testing.assert_allclose(w_out[target] / w_out[target].sum(), want / want.sum(), atol=1e-6)


def test_one_phantom_in_the_shadow_leaves_belief_and_speed_as_they_were():
    # the empty road, driven twice with the same keys; in the second, at step T0 the detector reports one
    # phantom at a point of the truck's shadow. With p_D = 0 there (p_detect_hidden), the Bernoulli update
    # calls it clutter: no weight, birth or settle count moves, so B_t and the commanded speed stay as they
    # were (to float rounding; the old filter took B_t off the hiding place and sped up)
    from aifdrive.agents import active_inference
    from aifdrive.agents.base import with_world
    from aifdrive.evaluation import rollout
    from aifdrive.world import sensor

    env = make_params("none")
    agent = active_inference.make(env, n_particles=32, n_policies=16, cem_iters=2, n_elites=4)
    params = with_world(agent.params, env)
    t0, n = 8, 16

    @jax.jit
    def drive(key, phantom_xy, phantom_on):
        obs0, s0, k_init, k_loop = rollout.start(key, env)

        def body(carry, xs):
            obs, s, a = carry
            k, t = xs
            ghost = phantom_on & (t == t0)
            obs = jnp.where(ghost, obs.at[6].set(1.0).at[7:9].set(phantom_xy), obs)
            k_act, k_step = jax.random.split(k)
            act, a2, info = agent.act(k_act, a, obs, params)
            obs2, s2, *_ = scenario.step(k_step, s, act, env)
            return (obs2, s2, a2), (info["presence_belief"], s2.ego_v_mps[0], obs[:2])

        _, out = jax.lax.scan(body, (obs0, s0, agent.init(k_init, params)), (jax.random.split(k_loop, n), jnp.arange(n)))
        return out

    key = jax.random.PRNGKey(3)
    b_ref, v_ref, ego = drive(key, jnp.zeros(2), False)
    found, ghost_xy = sensor.sample_phantom(jax.random.PRNGKey(1), ego[t0], env)
    assert bool(found) and not bool(scenario.visible(ego[t0], ghost_xy, env))
    b, v, _ = drive(key, ghost_xy, True)
    assert 0.3 < float(b_ref[t0]) < 0.95  # the hiding place is unresolved when the phantom comes
    assert float(jnp.max(jnp.abs(b - b_ref))) < 1e-4
    assert float(jnp.max(jnp.abs(v - v_ref))) < 1e-3
