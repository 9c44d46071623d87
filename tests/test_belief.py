"""Belief (RBPF with Conditional Reset): Kalman parity with NumPy, resampling, weights, reset,
detection lock-on, underflow, vmap, and the paper's figure 4a on scripted approaches through the world."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.agents import belief as bl
from aifdrive.agents import detections
from aifdrive.agents import prior
from aifdrive.agents import filtering
from aifdrive.world import scenario
from aifdrive.world.params import MODES, make_params

ENV = make_params("none")
BP = bl.BeliefParams()  # the defaults, N = 100
# a perfect sensor (p_D = 1 in view, no clutter): the empty road's B_t has a closed form (``_exact_presence``)
BP_EXACT = BP.replace(p_detect=1.0, clutter_rate_per_step=0.0)
BP_OFF = BP.replace(use_conditional_reset=False)
N_SEEDS = 8
T_STEPS = 70


# ----------------------------------------------------------------------------------------------------
# Compiled once per test run. Episodes step a jitted, vmapped (over N_SEEDS episodes) world step and
# filter step from Python: the test time is mostly compile time, and a lax.scan of the same steps
# compiles slower on a CPU. EnvParams and BeliefParams are traced arguments, so a new mode or a new
# b0 reuses the compiled code; only static fields (N, the reset switch) recompile.


def _filter_step(key, belief, obs, env, bp):
    belief, diag = bl.update_with_info(key, belief, obs, env, bp)
    summary = {
        "B": bl.presence_probability(belief),
        "est": bl.pedestrian_estimate(belief),
        "lse": jax.nn.logsumexp(belief.log_w),
        "min_eig": jnp.linalg.eigvalsh(belief.cov).min(),
        "asym": jnp.abs(belief.cov - jnp.swapaxes(belief.cov, -1, -2)).max(),
        "finite": jnp.all(jnp.isfinite(belief.log_w)) & jnp.all(jnp.isfinite(belief.mean)),
        **diag._asdict(),
    }
    return belief, summary


def _world_step(key, state, action, env):
    obs, state, *_ = scenario.step(key, state, action, env)
    return obs, state


JIT = {
    "update": jax.jit(bl.update),
    "update_with_info": jax.jit(bl.update_with_info),
    "correct": jax.jit(bl.correct),
    "anchors": jax.jit(prior.sample_anchors, static_argnums=1),
    "kalman_condition": jax.jit(filtering.kalman_condition),
    "v_kalman_condition": jax.jit(jax.vmap(filtering.kalman_condition, in_axes=(0, 0, None, None, None))),
    "condition_on_position": jax.jit(filtering.condition_on_position),
    "mean_dynamics": jax.jit(bl.mean_dynamics),
    "sample_behaviour": jax.jit(bl.sample_behaviour),
    "v_indices": jax.jit(jax.vmap(filtering.systematic_indices, in_axes=(0, None))),
    "v_init": jax.jit(jax.vmap(prior.init, in_axes=(0, None, None))),  # init ignores the reset switch: pass BP
    "v_filter_step": jax.jit(jax.vmap(_filter_step, in_axes=(0, 0, 0, None, None))),
    "v_reset": jax.jit(jax.vmap(scenario.reset, in_axes=(0, None))),
    "v_world_step": jax.jit(jax.vmap(_world_step, in_axes=(0, 0, None, None))),
}


def _keys(seed, *shape):
    """PRNG keys as a NumPy array: iterating over a JAX array would compile an unstack per shape."""
    return np.asarray(jax.random.split(jax.random.PRNGKey(seed), int(np.prod(shape)))).reshape(*shape, 2)


def _init(seed, bp=BP):
    """One initial belief (through the batched init: one compile for all)."""
    return jax.tree.map(lambda a: a[0], JIT["v_init"](_keys(seed, N_SEEDS), ENV, bp))


@pytest.fixture(scope="session")
def run_episodes():
    """(seed, env, bparams, actions (T, 2)) -> dict of (N_SEEDS, T, ...) arrays, "obs" included: the
    world driven by scripted actions, the filter fed its real observations."""

    def run(seed, env, bp, actions):
        keys = _keys(seed, actions.shape[0] + 1, 2, N_SEEDS)
        _, state = JIT["v_reset"](keys[0, 0], env)
        belief = JIT["v_init"](keys[0, 1], env, bp.replace(use_conditional_reset=True))
        rows = []
        for t in range(actions.shape[0]):
            obs, state = JIT["v_world_step"](keys[t + 1, 0], state, actions[t], env)
            belief, summary = JIT["v_filter_step"](keys[t + 1, 1], belief, obs, env, bp)
            rows.append({**summary, "obs": obs})
        rows = jax.device_get(rows)
        return {k: np.stack([r[k] for r in rows], axis=1) for k in rows[0]}

    return run


def _slowing(v_end_mps=3.0, decel_mps2=-2.0):
    """Brake from 10 m/s to v_end, then hold it (a cautious approach that keeps the truck's shadow long)."""
    a = np.zeros((T_STEPS, 2), np.float32)
    a[: int(round((10.0 - v_end_mps) / -decel_mps2 / ENV.dt_s)), 0] = decel_mps2
    return jnp.asarray(a)


CONSTANT = jnp.zeros((T_STEPS, 2), jnp.float32)  # 10 m/s throughout


def _exact_presence(ego_xy_m, bp, n_samples=20_000):
    """The exact posterior B_t for an empty road under the agent's prior with a static hidden pedestrian:
    b0 h / (b0 h + 1 - b0), h = share of prior hiding places not yet seen from any ego position so far."""
    start = jnp.array([ENV.ego_x0_m, ENV.ego_y0_m])
    places = JIT["anchors"](jax.random.PRNGKey(123), n_samples, start, ENV, bp)
    hidden = ~scenario.visible(jnp.asarray(ego_xy_m)[:, None, :], places[None], ENV)
    h = np.cumprod(np.asarray(hidden), axis=0).mean(axis=1)
    return bp.b0 * h / (bp.b0 * h + 1.0 - bp.b0), h


@pytest.fixture(scope="session")
def slowing_empty(run_episodes):
    acts = _slowing()
    return run_episodes(0, ENV, BP_EXACT, acts), run_episodes(0, ENV, BP_EXACT.replace(use_conditional_reset=False), acts)


# ----------------------------------------------------------------------------------------------------
# Kalman primitives against a plain NumPy reference


def _np_predict(m, P, F, u, Q):
    return F @ m + u, F @ P @ F.T + Q


def _np_condition(m, P, y, H, R):
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    r = y - H @ m
    ll = -0.5 * (r @ np.linalg.solve(S, r) + np.log(np.linalg.det(S)) + len(y) * np.log(2 * np.pi))
    return m + K @ r, (np.eye(len(m)) - K @ H) @ P, ll


def _random_spd(rng, d):
    A = rng.normal(size=(d, d))
    return A @ A.T + 0.5 * np.eye(d)


@pytest.mark.parametrize("seed", range(4))
def test_kalman_predict_matches_numpy(seed):
    rng = np.random.default_rng(seed)
    m, P, F, u, Q = rng.normal(size=4), _random_spd(rng, 4), rng.normal(size=(4, 4)), rng.normal(size=4), _random_spd(rng, 4)
    got = filtering.kalman_predict(*(jnp.asarray(a, jnp.float32) for a in (m, P, F, u, Q)))
    for g, w in zip(got, _np_predict(m, P, F, u, Q)):
        np.testing.assert_allclose(np.asarray(g), w, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("seed,m_obs", [(0, 1), (1, 2), (2, 2), (3, 3)])
def test_kalman_condition_matches_numpy(seed, m_obs):
    rng = np.random.default_rng(seed)
    m, P, H = rng.normal(size=4), _random_spd(rng, 4), rng.normal(size=(m_obs, 4))
    y, R = rng.normal(size=m_obs), _random_spd(rng, m_obs)
    got = JIT["kalman_condition"](*(jnp.asarray(a, jnp.float32) for a in (m, P, y, H, R)))
    for g, w in zip(got, _np_condition(m, P, y, H, R)):
        np.testing.assert_allclose(np.asarray(g), w, rtol=2e-3, atol=2e-3)


def test_batched_position_update_equals_the_generic_one():
    rng = np.random.default_rng(7)
    means = jnp.asarray(rng.normal(size=(5, 4)), jnp.float32)
    covs = jnp.asarray(np.stack([_random_spd(rng, 4) for _ in range(5)]), jnp.float32)
    y = jnp.array([0.3, -1.2], jnp.float32)
    H, R = bl.observation_matrices(BP)
    ref = JIT["v_kalman_condition"](means, covs, y, H, R)
    got = JIT["condition_on_position"](means, covs, y, R)
    for g, w in zip(got, ref):
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-4, atol=2e-5)


# ----------------------------------------------------------------------------------------------------
# transition model


def test_transition_model_is_the_mean_dynamics_and_relaxes_to_the_target():
    F, B, Q = bl.transition_matrices(BP, ENV)
    np.testing.assert_allclose(np.asarray(Q), np.asarray(Q.T))
    assert float(jnp.linalg.eigvalsh(Q).min()) >= -1e-9
    m = jnp.array([[12.0, -4.0, 0.0, 0.0], [12.0, -3.0, 0.0, 2.0]])
    crossing, speed = jnp.array([True, False]), jnp.array([5.0, 5.0])
    np.testing.assert_allclose(np.asarray(JIT["mean_dynamics"](m, crossing, speed, BP, ENV)),
                               np.asarray(m @ F.T + jnp.where(crossing, speed, 0.0)[:, None] * B), rtol=1e-6)  # fmt: skip
    for _ in range(60):  # 6 s = 12 time constants
        m = JIT["mean_dynamics"](m, crossing, speed, BP, ENV)
    np.testing.assert_allclose(np.asarray(m[:, 3]), [5.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(np.asarray(m[:, 0]), [12.0, 12.0])  # pedestrians walk across the road only
    # broadcasts over planner batches (M, N, 4)
    assert bl.mean_dynamics(jnp.zeros((3, 2, 4)), jnp.ones((3, 2), bool), jnp.ones((3, 2)), BP, ENV).shape == (3, 2, 4)


def test_behaviour_transitions_follow_their_hazards():
    n = 20_000
    p = lambda rate: 1 - np.exp(-rate * ENV.dt_s)
    within = lambda share, q: abs(share - q) < 5 * np.sqrt(q * (1 - q) / n) + 1e-6  # 5 sigma
    crossing, speed = JIT["sample_behaviour"](jax.random.PRNGKey(0), jnp.zeros(n, bool), jnp.full(n, 3.0), BP, ENV)
    c, s = np.asarray(crossing), np.asarray(speed)
    assert within(c.mean(), p(BP.hazard_per_s))
    assert s[c].min() >= BP.cross_speed_lo_mps and s[c].max() <= BP.cross_speed_hi_mps  # drawn at the onset
    assert np.all(s[~c] == 3.0)
    crossing, speed = JIT["sample_behaviour"](jax.random.PRNGKey(1), jnp.ones(n, bool), jnp.full(n, 3.0), BP, ENV)
    c, s = np.asarray(crossing), np.asarray(speed)
    assert within(1 - c.mean(), p(BP.stop_hazard_per_s))
    assert within((s < 0).mean(), p(BP.turn_hazard_per_s) * (1 - p(BP.stop_hazard_per_s)))
    assert np.all(s[~c] == 3.0) and np.all(np.abs(s) == 3.0)  # a turn flips the speed; standing keeps |v|


# ----------------------------------------------------------------------------------------------------
# resampling and initial belief


def test_systematic_resampling_is_unbiased_with_floor_or_ceil_copies():
    n, trials = 10, 4000
    log_w = jnp.asarray(np.log(np.random.default_rng(0).dirichlet(np.ones(n))), jnp.float32)
    w = np.asarray(jax.nn.softmax(log_w), np.float64)
    offsets = jnp.asarray(np.random.default_rng(1).uniform(size=trials), jnp.float32)  # the one draw per call
    idx = JIT["v_indices"](offsets, log_w)
    counts = np.stack([np.bincount(np.asarray(i), minlength=n) for i in idx])
    # each count is floor or ceil of N w_j, so its variance is at most 1/4: the mean of `trials` draws
    # lies within 5 sigma = 5 * 0.5 / sqrt(trials) of N w_j
    np.testing.assert_array_less(np.abs(counts.mean(0) - n * w), 5 * 0.5 / np.sqrt(trials))
    assert np.all(counts >= np.floor(n * w - 1e-4)) and np.all(counts <= np.ceil(n * w + 1e-4))
    assert np.all(counts.sum(1) == n)
    # a different number of draws than particles
    idx7 = filtering.systematic_resample(jax.random.PRNGKey(2), log_w, 7)
    assert idx7.shape == (7,) and int(idx7.max()) < n


def test_init_matches_the_prior():
    b = _init(0)
    n = BP.n_particles
    assert abs(float(bl.presence_probability(b)) - BP.b0) <= 1.0 / n
    assert abs(float(jax.nn.logsumexp(b.log_w))) < 1e-5 and np.ptp(np.asarray(b.log_w)) == 0
    lo, hi = prior.hiding_region(ENV, BP)
    xy = np.asarray(b.anchor[:, :2])
    assert np.all(xy >= np.asarray(lo)) and np.all(xy <= np.asarray(hi))
    start = jnp.array([ENV.ego_x0_m, ENV.ego_y0_m])
    assert not bool(jnp.any(scenario.visible(start, b.anchor[:, :2], ENV)))
    np.testing.assert_array_equal(np.asarray(b.mean), np.asarray(b.anchor))
    assert np.all(np.asarray(b.anchor[:, 2:]) == 0) and not bool(b.crossing.any())
    assert float(jnp.linalg.eigvalsh(b.cov).min()) > 0
    # the prior spreads over the hiding region (not a few points)
    assert np.ptp(xy[:, 0]) > 0.8 * BP.hide_depth_m and np.ptp(xy[:, 1]) > 0.8 * ENV.occ_width_m


def test_prior_falls_back_to_a_hidden_point_when_nothing_is_hidden():
    past_the_truck = jnp.array([30.0, 0.0])  # everything behind the truck is in view from here
    xy = JIT["anchors"](jax.random.PRNGKey(0), 20_000, past_the_truck, ENV, BP)
    np.testing.assert_allclose(np.asarray(xy), np.broadcast_to(np.asarray(prior.fallback_hiding_place(ENV)), xy.shape))
    start = jnp.array([ENV.ego_x0_m, ENV.ego_y0_m])
    assert not bool(scenario.visible(start, prior.fallback_hiding_place(ENV), ENV))


@pytest.mark.parametrize("changes,field", [
    (dict(b0=1.5), "b0"), (dict(p_detect=1.5), "p_detect"), (dict(n_particles=0), "n_particles"),
    (dict(cross_speed_lo_mps=9.0), "cross_speed_lo_mps"), (dict(meas_std_m=0.0), "meas_std_m"),
    (dict(p_detect_hidden=0.95), "p_detect_hidden"),
    (dict(clutter_rate_per_step=-1.0), "clutter_rate_per_step"), (dict(use_conditional_reset="yes"), "use_conditional_reset"),
    (dict(n_particles=1), "birth_fraction"), (dict(hazard_per_s=-1.0), "hazard_per_s"),
])  # fmt: skip
def test_bad_belief_parameters_are_refused_by_name(changes, field):
    with pytest.raises(ValueError, match=field):
        bl.BeliefParams(**changes)


# ----------------------------------------------------------------------------------------------------
# the correction step, case by case


def _two_particle_belief(anchor_xy, mean_xy, z, crossing=(False, False)):
    anchor = jnp.concatenate([jnp.asarray(anchor_xy, jnp.float32), jnp.zeros((2, 2))], axis=1)
    mean = jnp.concatenate([jnp.asarray(mean_xy, jnp.float32), jnp.array([[0.0, 3.0], [0.0, 3.0]])], axis=1)
    return bl.Belief(
        log_w=jnp.log(jnp.array([0.5, 0.5])), z=jnp.asarray(z, jnp.float32), mean=mean,
        cov=jnp.broadcast_to(bl.anchor_cov(BP) * 2.0, (2, 4, 4)), anchor=anchor,
        crossing=jnp.asarray(crossing), cross_speed_mps=jnp.array([3.0, 3.0]),
    )  # fmt: skip


def _obs(ego_xy, seen=False, ped_xy=(0.0, 0.0), collided=False):
    return jnp.array([*ego_xy, 10.0, 0, 0, 0, float(seen), *(ped_xy if seen else (0.0, 0.0)), float(collided)], jnp.float32)


BP2 = BP.replace(n_particles=2, birth_fraction=0.0, resample_ess_frac=0.0)  # no resampling: inspect weights
BP2_OFF = BP2.replace(use_conditional_reset=False)  # only used eagerly (no compile)
EGO_FAR = (-20.0, 0.0)  # the whole hiding region is in the truck's shadow from here


def test_conditional_reset_returns_unresolved_particles_to_their_anchor():
    # particle 0 wandered but is still hidden (anchor hidden: o_r = 0); particle 1 wandered into view (o_r = 1)
    b = _two_particle_belief([[12.0, -5.0], [12.0, -5.0]], [[12.0, -4.0], [12.0, 0.5]], [1.0, 1.0], (True, True))
    o_p, o_r = bl.predicted_observation(b, jnp.array(EGO_FAR), ENV)
    np.testing.assert_array_equal(np.asarray(o_r), [False, True])
    np.testing.assert_array_equal(np.asarray(o_p), [False, True])
    out = JIT["correct"](jax.random.PRNGKey(0), b, _obs(EGO_FAR), ENV, BP2)
    np.testing.assert_array_equal(np.asarray(out.mean[0]), np.asarray(b.anchor[0]))
    np.testing.assert_array_equal(np.asarray(out.cov[0]), np.asarray(bl.anchor_cov(BP2)))
    np.testing.assert_array_equal(np.asarray(out.crossing), [False, True])
    np.testing.assert_array_equal(np.asarray(out.mean[1]), np.asarray(b.mean[1]))
    # the resolved particle was predicted visible and not seen: it loses (1 - p_detect) / (1 - p_detect_hidden)
    ratio = float(jnp.exp(out.log_w[1] - out.log_w[0]))
    np.testing.assert_allclose(ratio, (1 - BP.p_detect) / (1 - BP.p_detect_hidden), rtol=1e-4)
    # switched off, nothing is reset
    off, u = bl.conditional_reset(b, jnp.array(False), o_r, BP2_OFF)
    assert not bool(u.any())
    np.testing.assert_array_equal(np.asarray(off.mean), np.asarray(b.mean))
    np.testing.assert_array_equal(np.asarray(off.crossing), [True, True])
    # and a detection never resets
    _, u = bl.conditional_reset(b, jnp.array(True), o_r, BP2)
    assert not bool(u.any())


def test_p_exist_table():
    # z x (position in view, hidden): only a present pedestrian predicted in view is expected to be detected
    seen, hidden = [12.0, 0.5], [12.0, -4.0]
    b = _two_particle_belief([hidden, hidden], [seen, hidden], [1.0, 1.0])
    b = jax.tree.map(lambda x, y: jnp.concatenate([x, y]), b, b._replace(z=jnp.zeros(2)))
    o_p_pred, _ = bl.predicted_observation(b, jnp.array(EGO_FAR), ENV)
    np.testing.assert_array_equal(np.asarray(o_p_pred), [True, False, False, False])
    np.testing.assert_allclose(np.asarray(bl.detection_probability(o_p_pred, BP)),
                               [BP.p_detect, BP.p_detect_hidden, BP.p_detect_hidden, BP.p_detect_hidden], rtol=1e-6)  # fmt: skip


def test_hidden_and_absent_are_equally_likely_when_nothing_is_seen():
    # z=1 hidden at an unresolved anchor vs z=0: no detection is no evidence (this is what keeps B_t at B0)
    b = _two_particle_belief([[12.0, -5.0], [12.0, -5.0]], [[12.0, -5.0], [12.0, -5.0]], [1.0, 0.0])
    out = JIT["correct"](jax.random.PRNGKey(0), b, _obs(EGO_FAR), ENV, BP2)
    np.testing.assert_allclose(np.asarray(jnp.exp(out.log_w)), [0.5, 0.5], rtol=1e-5)


def test_anchor_in_view_but_pedestrian_hidden_is_not_penalised():
    # o_r = 1 through the anchor while the current position is hidden: no reset, and since the
    # particle's pedestrian is predicted hidden, not seeing it is no evidence against it
    ego = jnp.array([8.0, 0.0])
    anchor, hidden_now = [12.0, -2.5], [10.2, -5.5]
    assert bool(scenario.visible(ego, jnp.array(anchor), ENV)) and not bool(scenario.visible(ego, jnp.array(hidden_now), ENV))
    b = _two_particle_belief([anchor, anchor], [hidden_now, hidden_now], [1.0, 0.0])
    out = JIT["correct"](jax.random.PRNGKey(0), b, _obs(tuple(ego.tolist())), ENV, BP2)
    np.testing.assert_allclose(np.asarray(jnp.exp(out.log_w)), [0.5, 0.5], rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(out.mean), np.asarray(b.mean))


# ----------------------------------------------------------------------------------------------------
# the paper's figure 4a on scripted approaches through the world


def test_reset_keeps_presence_at_the_exact_posterior_and_without_it_belief_decays(slowing_empty):
    on, off = slowing_empty
    exact, hidden = _exact_presence(on["obs"][0, :, :2], BP_EXACT)
    unresolved = hidden >= 0.9  # at least 90% of the prior's hiding places not yet seen
    assert unresolved.sum() >= 45  # 4.5 s of unresolved approach
    B_on, B_off = on["B"][:, unresolved], off["B"][:, unresolved]
    assert on["n_reset"].max() > 0 and off["n_reset"].max() == 0
    # with reset: stays near B0, at the exact posterior of an agent that knows hidden pedestrians stay hidden
    assert B_on.min() >= 0.75
    np.testing.assert_allclose(B_on.mean(0), exact[unresolved], atol=0.015)
    # without: not seeing the crossing hypotheses emerge drains the belief while nothing has been resolved:
    # by the end of the unresolved approach its odds of presence are < 1/5 of the reset's (measured: at most
    # 0.15). Hypotheses that turned back walk on into the shadow, out of reach of every observation, and hold
    # B_t near 0.3 (measured: mean 0.31, at most 0.36; 0.23 once the hiding place is in view)
    last = np.flatnonzero(unresolved)[-1]
    assert np.all(np.diff(B_off.mean(0)) <= 1e-3)  # decays (on average) throughout
    assert B_off[:, -1].mean() < 0.4 and B_off[:, -1].max() < 0.45
    odds = lambda p: p / (1.0 - p)
    assert np.all(odds(off["B"][:, last]) < 0.2 * odds(on["B"][:, last]))
    assert off["B"][:, -1].mean() < 0.3  # and lower still as the hiding place comes into view


def test_presence_falls_when_the_hiding_place_is_seen_empty(run_episodes):
    out = run_episodes(1, ENV, BP_EXACT, CONSTANT)
    ego_x = out["obs"][0, :, 0]
    exact, hidden = _exact_presence(out["obs"][0, :, :2], BP_EXACT)
    resolving = (hidden < 0.9) & (hidden > 0.0)
    assert resolving.sum() >= 5
    np.testing.assert_allclose(out["B"].mean(0)[resolving], exact[resolving], atol=0.06)
    assert np.all(out["B"][:, ego_x >= 10.5] < 0.02)  # everything behind the truck has been seen empty


@pytest.mark.parametrize("reset", [True, False])
@pytest.mark.parametrize("approach", ["constant", "slowing"])
def test_a_seen_pedestrian_is_believed_within_3_steps_and_tracked(run_episodes, reset, approach):
    bp = BP if reset else BP_OFF
    acts = CONSTANT if approach == "constant" else _slowing()
    for i, mode in enumerate(MODES):
        out = run_episodes(10 + i, make_params(mode), bp, acts)
        seen = out["obs"][..., 6] > 0.5
        assert seen.any(axis=1).all(), mode
        for s in range(N_SEEDS):
            idx = np.flatnonzero(seen[s])
            t0 = idx[0]
            assert out["B"][s, t0 + 2] > 0.95, (mode, s, out["B"][s, t0 - 1: t0 + 3])
            later = idx[idx >= t0 + 2]  # the filtered position (z=1 weighted mean) tracks the measurement
            err = np.linalg.norm(out["est"][s, later, :2] - out["obs"][s, later, 7:9], axis=-1)
            # within the agent's own measurement noise on average (1 sigma); at worst 3 sigma, or 0.4 m where a
            # run-up outpaces the filter's 3 m/s^2 process noise (deceptive's sprint at up to 8 m/s^2, sudden
            # appearance's jump to half its top speed: measured up to 0.30 m, a step or two behind)
            worst_m = max(3 * bp.meas_std_m, 0.4)
            assert err.mean() < bp.meas_std_m and err.max() < worst_m, (mode, s, err.mean(), err.max())


def test_weights_stay_normalised_finite_and_covariances_spd(run_episodes, slowing_empty):
    outs = [*slowing_empty, run_episodes(20, make_params("random"), BP, CONSTANT)]
    for out in outs:
        assert np.all(out["finite"])
        assert np.abs(out["lse"]).max() < 1e-4
        assert out["min_eig"].min() > 0 and out["asym"].max() < 1e-5
        # the diagnostics: resampled whenever births entered and whenever the ESS fell below its threshold
        seen = out["obs"][..., 6] > 0.5
        assert np.all(out["resampled"][out["birth_share"] > 0]) and np.all(out["resampled"][out["ess"] < BP.resample_ess_frac * BP.n_particles])
        assert out["ess"].min() >= 1.0 - 1e-3 and out["ess"].max() <= BP.n_particles * (1 + 1e-4)
        assert np.all(out["birth_share"][~seen] == 0.0)


# ----------------------------------------------------------------------------------------------------
# underflow, birth, vmap


def test_a_detection_far_from_every_particle_locks_on_without_nan():
    for ped in ((30.0, 4.0), (1e4, 1e4)):  # beyond the prior; absurdly far (both in view)
        b = _init(0)
        Bs = []
        for t, k in enumerate(_keys(1, 4)):
            meas = (ped[0], ped[1] + 0.3 * t)
            b, info = JIT["update_with_info"](k, b, _obs((0.0, 0.0), True, meas), ENV, BP)
            # no particle explains the first detection: it is weighed between a birth and clutter (births take
            # birth_prob p_D / (birth_prob p_D + clutter_rate) of it); from the second on the born particles do
            share = BP.birth_prob * BP.p_detect / (BP.birth_prob * BP.p_detect + BP.clutter_rate_per_step)
            if t == 0:
                np.testing.assert_allclose(float(info.birth_share), share, rtol=0.05)
            else:
                assert float(info.birth_share) < 0.05, (t, info)
            assert bool(jnp.all(jnp.isfinite(b.log_w))) and bool(jnp.all(jnp.isfinite(b.mean)))
            assert abs(float(jax.nn.logsumexp(b.log_w))) < 1e-4
            Bs.append(float(bl.presence_probability(b)))
        assert Bs[2] > 0.95 and Bs[3] > 0.95, Bs
        err_m = np.linalg.norm(np.asarray(bl.pedestrian_estimate(b)[:2]) - np.array(meas))
        assert err_m < 3 * BP.meas_std_m, err_m


def test_b0_zero_without_births_never_believes():
    bp = BP.replace(b0=0.0, birth_prob=0.0)  # traced fields: no recompile
    b = _init(0, bp)
    for t, k in enumerate(_keys(1, 3)):
        b = JIT["update"](k, b, _obs((5.0, 0.0), True, (12.0, -1.0 + 0.3 * t)), ENV, bp)
    assert float(bl.presence_probability(b)) == 0.0 and bool(jnp.all(jnp.isfinite(b.log_w)))


def test_update_vmaps_over_a_batch_of_beliefs():
    keys = _keys(0, N_SEEDS)
    beliefs = JIT["v_init"](keys, ENV, BP)
    obs = jnp.stack([_obs((float(i), 0.0), i % 2 == 1, (12.0, -1.5 + 0.1 * i)) for i in range(N_SEEDS)])
    batched, _ = JIT["v_filter_step"](keys, beliefs, obs, ENV, BP)
    assert batched.mean.shape == (N_SEEDS, BP.n_particles, 4)
    for i in range(N_SEEDS):
        single = JIT["update"](keys[i], jax.tree.map(lambda a: a[i], beliefs), obs[i], ENV, BP)
        for got, want in zip(jax.tree.leaves(jax.tree.map(lambda a: a[i], batched)), jax.tree.leaves(single)):
            np.testing.assert_allclose(np.asarray(got, np.float32), np.asarray(want, np.float32), rtol=1e-5, atol=1e-5)


def test_a_pedestrian_seen_standing_walks_on_at_the_standing_priors_hazard_settles_and_a_step_away_resets_it():
    env = make_params("none")
    bp = bl.BeliefParams()
    obs_at = lambda x, y, seen=1.0: jnp.array([0, 0, 10, 0, 0, 0, seen, x, y, 0], jnp.float32)
    still, t, hazards, times = jnp.zeros(2), jnp.zeros(()), [], []
    for k in range(15):
        still, t, p = detections.settle(still, t, obs_at(12.0, -1.0 + 0.01 * k), env, bp)
        hazards.append(float(p.hazard_per_s))
        times.append(float(t))
    assert hazards[0] == 1.0 and times[0] == 0.0  # the first detection: not yet seen standing
    np.testing.assert_allclose(times, 0.1 * np.arange(15), atol=1e-5)
    want = [float(detections.resume_hazard(jnp.float32(x), bp)) for x in times[1:]]
    np.testing.assert_allclose(hazards[1:], want, rtol=1e-6)
    # who has stood a while is likelier to stay: the hazard falls from ~1.4/s to under 0.1/s by 1.4 s
    assert hazards[1] > 1.3 and hazards[5] < 1.0 and hazards[14] < 0.1
    settled = [bool(detections.settled(jnp.float32(x), bp)) for x in times]
    assert settled.index(True) == 10 and all(settled[10:])  # the fit settles at 0.98 s
    _, t_moved, p = detections.settle(still, t, obs_at(12.0, 0.0), env, bp)  # 1 m from where it stood
    assert float(t_moved) == 0.0 and float(p.hazard_per_s) == 1.0
    # a step without a detection (a miss) and a detection from the truck's shadow (clutter) leave the count
    _, t_missed, _ = detections.settle(still, t, obs_at(0.0, 0.0, seen=0.0), env, bp)
    assert float(t_missed) == float(t)
    _, t_shadow, _ = detections.settle(still, t, obs_at(float(env.occ_cx_m + 0.5 * env.occ_length_m + 0.5), float(env.occ_cy_m)), env, bp)
    assert float(t_shadow) == float(t)
    off = bl.BeliefParams(standing_prior=False)
    assert detections.settle(still, t, obs_at(12.0, -0.86), env, off)[2] is off  # the paper's constant hazard
    assert not bool(detections.settled(t, off)) and not bool(detections.settled(t_moved, bp))


def test_the_standing_priors_hazard_is_minus_the_slope_of_its_log_survival():
    """h(tau) = -d log S / d tau for the fitted prior (pi, k != 1 at work), and finite far into the tail, where
    a prior with pi = 0 has S = 0 in float32 and the gamma's hazard tends to 1 / theta."""
    bp = bl.BeliefParams()
    taus = jnp.linspace(0.1, 6.0, 60)
    eps = 1e-3
    slope = -(jnp.log(detections.stand_survival(taus + eps, bp)) - jnp.log(detections.stand_survival(taus - eps, bp))) / (2 * eps)
    np.testing.assert_allclose(np.asarray(detections.resume_hazard(taus, bp)), np.asarray(slope), rtol=0.02, atol=2e-3)
    tail = bp.replace(stay_prob=0.0, stand_shape=2.0, stand_scale_s=0.1)
    h = np.asarray(detections.resume_hazard(jnp.array([5.0, 50.0, 500.0]), tail))
    assert np.all(np.isfinite(h)) and np.all(h > 0.0) and h[-1] == pytest.approx(10.0)


def test_with_a_constant_hazard_the_standing_prior_is_the_markov_model():
    """pi = 0 and k = 1: S(tau) = exp(-tau / theta), h(tau) = 1 / theta at every tau, and the filter's predict
    step with settle's hazard is the one with the constant hazard_per_s."""
    env = make_params("random")
    markov = bl.BeliefParams(stay_prob=0.0, stand_shape=1.0, stand_scale_s=0.5)
    taus = jnp.linspace(0.0, 10.0, 101)
    np.testing.assert_allclose(np.asarray(detections.resume_hazard(taus, markov)), 2.0, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(detections.stand_survival(taus, markov)), np.exp(-np.asarray(taus) / 0.5), rtol=1e-5, atol=1e-7)
    obs = jnp.array([0, 0, 10, 0, 0, 0, 1.0, 12.0, -1.0, 0], jnp.float32)
    _, _, hazard_of = detections.settle(jnp.array([12.0, -1.0]), jnp.float32(2.0), obs, env, markov)
    key, belief = jax.random.PRNGKey(3), prior.init(jax.random.PRNGKey(4), env, BP)
    got = bl.predict(key, belief, env, BP.replace(hazard_per_s=hazard_of.hazard_per_s))
    want = bl.predict(key, belief, env, BP.replace(hazard_per_s=2.0))
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(np.asarray(g, np.float32), np.asarray(w, np.float32), rtol=1e-5, atol=1e-5)


def _read_noise(noise_std_m, n_steps, bparams=BP, phantom_at=None, seed=0):
    """Run ``adapt_noise`` over a pedestrian walking 1.4 m/s across, seen from an ego 15 m before it, with
    detections of noise ``noise_std_m`` (one replaced by a detection 8 m away at step ``phantom_at``);
    returns the read meas_std_m after each step (n_steps,)."""
    env = make_params()
    t = np.arange(n_steps) * env.dt_s
    true_xy = np.stack([np.full(n_steps, 15.0), -2.0 + 1.4 * t], axis=1)
    ego = (0.0, 0.0)
    assert bool(np.all(np.asarray(scenario.visible(jnp.array(ego), jnp.asarray(true_xy, jnp.float32), env))))
    det = true_xy + noise_std_m * np.random.default_rng(seed).standard_normal(true_xy.shape)
    if phantom_at is not None:
        det[phantom_at] += (8.0, 0.0)

    def body(track, y):
        track, bp = detections.adapt_noise(track, _obs(ego, seen=True, ped_xy=y), env, bparams)
        return track, bp.meas_std_m

    _, read = jax.lax.scan(body, detections.init_noise_track(bparams), jnp.asarray(det, jnp.float32))
    return np.asarray(read)


def test_the_read_noise_finds_the_sensors_noise_and_stays_at_the_told_one_on_a_clean_sensor():
    read = _read_noise(0.4, 60)
    assert 0.3 < np.median(read[12:]) < 0.5  # the median of the detections so far reaches it from the told 0.1 m within 1.2 s
    assert np.all(_read_noise(0.0, 60) == BP.meas_std_m)  # the told noise is the floor, exactly
    assert np.all(_read_noise(0.4, 60, BP.replace(noise_window=0)) == BP.meas_std_m)  # off: told only


def test_one_phantom_leaves_the_read_noise_where_it_was():
    """A phantom 8 m off enters three second differences, each beyond the validation gate: whether it comes
    at the first sightings or later, the read noise does not move."""
    for at in (3, 20):
        assert np.all(_read_noise(0.02, 40, phantom_at=at) == BP.meas_std_m)
    read = _read_noise(0.4, 60, phantom_at=30)
    assert np.allclose(read[:30], _read_noise(0.4, 30)) and 0.3 < np.median(read[30:]) < 0.5


def test_the_window_median_counts_only_filled_slots():
    inf = np.inf
    med = lambda v: float(detections.window_median(jnp.asarray(v, jnp.float32)))
    assert med([inf, inf, inf]) == inf and med([2.0, inf, inf]) == 2.0
    assert med([3.0, 1.0, inf, inf]) == 2.0 and med([5.0, 1.0, 3.0, inf]) == 3.0
