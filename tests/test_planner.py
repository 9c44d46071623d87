"""MPPI-CEM on toy costs; EFE terms and their switches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.agents import active_inference, collision, contingency, efe, features, planner, preferences
from aifdrive.world import scenario
from aifdrive.world.params import make_params

ENV = make_params("none")


def _prefs(**changes):
    """The paper's preferences (those of the open-loop planners) with ``changes``."""
    return preferences.Preferences(**{**preferences.PAPER_PREFERENCES, **changes})


PP = planner.PlannerParams(n_policies=64, horizon=20, cem_iters=8, n_elites=8, crawl_speed_mps=2.0)


def _quadratic(target):
    return lambda a: jnp.sum(jnp.square(a - target), axis=(1, 2))


@pytest.fixture(scope="module")
def toy_plan():
    target = jnp.array([1.0, -0.5])
    fn = jax.jit(lambda k, m: planner.plan(k, m, _quadratic(target), PP, ENV))
    return target, fn(jax.random.PRNGKey(0), jnp.zeros((PP.horizon, 2)))


def test_finds_the_optimum_of_a_toy_cost(toy_plan):
    target, res = toy_plan
    np.testing.assert_allclose(np.asarray(res.actions_mps2).mean(0), np.asarray(target), atol=0.1)
    assert float(jnp.abs(res.actions_mps2 - target).max()) < 0.5


def test_cem_refit_shrinks_the_std(toy_plan):
    _, res = toy_plan
    assert bool(jnp.all(res.std_mps2 < planner.initial_std(PP)))


def test_plan_respects_the_ego_limits():
    # the optimum lies outside the limits: the plan sits on them
    res = planner.plan(jax.random.PRNGKey(1), jnp.zeros((PP.horizon, 2)), _quadratic(jnp.array([-50.0, 50.0])), PP, ENV)
    a = np.asarray(res.actions_mps2)
    assert a[:, 0].min() >= ENV.ego_accel_lon_min_mps2 - 1e-6 and a[:, 1].max() <= ENV.ego_accel_lat_max_mps2 + 1e-6
    assert a[:, 0].mean() < -2.5 and a[:, 1].mean() > 0.5  # pushed towards the binding limits


def test_mppi_weights_are_a_distribution(toy_plan):
    _, res = toy_plan
    assert abs(float(res.weights.sum()) - 1.0) < 1e-5 and bool(jnp.all(res.weights >= 0))


def test_smooth_noise_interpolates_between_knots():
    n = planner.smooth_noise(jax.random.PRNGKey(0), 3, 20, 5)
    assert n.shape == (3, 20, 2)
    second_diff = jnp.diff(n, 2, axis=1)
    # piecewise linear: second differences vanish except at knots
    interior = [i for i in range(18) if (i + 1) % 5 != 0]
    np.testing.assert_allclose(np.asarray(second_diff[:, interior]), 0.0, atol=1e-5)


def test_shift_plan_drops_the_executed_action():
    a = jnp.arange(10.0).reshape(5, 2)
    np.testing.assert_array_equal(np.asarray(planner.shift_plan(a)), [[2, 3], [4, 5], [6, 7], [8, 9], [8, 9]])


def _one_candidate(speed_mps=10.0, y_m=0.0):
    xy = jnp.stack([jnp.linspace(0.0, 10.0, 10), jnp.full(10, y_m)], -1)[None]
    v = jnp.stack([jnp.full(10, speed_mps), jnp.zeros(10)], -1)[None]
    return xy, v, jnp.zeros_like(v)


@jax.jit
def _terms(xy, v, a, ped_xy, weight, prefs, seen_now=None):
    """The EFE terms (M, T) of given ego rollouts; one compile per shape and per set of switches."""
    return efe.step_terms(xy, v, a, features.pedestrian_features(ped_xy, weight, prefs, ENV, seen_now), prefs, ENV)


def test_collision_term_counts_only_present_pedestrians():
    xy, v, a = _one_candidate()
    ped = jnp.broadcast_to(jnp.array([5.0, 0.0]), (2, 10, 2))  # on the ego's path
    prefs = _prefs()
    present = _terms(xy, v, a, ped, jnp.array([0.5, 0.0]), prefs)["collision"]
    absent = _terms(xy, v, a, ped, jnp.array([0.0, 0.0]), prefs)["collision"]
    assert float(present.sum()) > 10 * float(absent.sum()) + 1.0


@pytest.mark.parametrize("term", preferences.TERMS)
def test_each_switch_turns_its_term_off(term):
    xy, v, a = _one_candidate(speed_mps=4.0, y_m=4.3)  # slow, off-lane, at the left edge
    a = a + 1.0
    ped = jnp.stack([jnp.full((10,), 6.0), jnp.linspace(-4.0, 3.0, 10)], -1)[None].repeat(2, 0)
    if term == "contingency":  # a hidden pedestrian standing in the lane ahead, seen in time to brake for
        xy, v, a = _one_candidate(speed_mps=4.0)
        ped = jnp.broadcast_to(jnp.array([10.5, 0.0]), (2, 10, 2))
    w = jnp.array([0.5, 0.5])
    hidden_now = jnp.array([False, False])  # so that a later sighting tells them apart
    full_margin = dict(margin_speed_mps=0.0)  # the slow candidate meets the soft zone of the full margin
    on = _terms(xy, v, a, ped, w, _prefs(**full_margin), hidden_now)
    off = _terms(xy, v, a, ped, w, _prefs(**full_margin, **{preferences.SWITCHES[term]: False}), hidden_now)
    assert float(jnp.abs(on[term]).sum()) > 0 and float(jnp.abs(off[term]).sum()) == 0
    for other in set(preferences.TERMS) - {term}:
        np.testing.assert_array_equal(np.asarray(on[other]), np.asarray(off[other]))


def test_g_is_the_signed_sum_of_the_terms_in_the_paper_order():
    # G must be the explicit sum, bit for bit (the order of float additions is part of the result)
    k = jax.random.split(jax.random.PRNGKey(4), 4)
    xy = jax.random.uniform(k[0], (16, 20, 2), minval=-4.0, maxval=4.0)
    v, a = jax.random.normal(k[1], (16, 20, 2)) + jnp.array([8.0, 0.0]), jax.random.normal(k[2], (16, 20, 2))
    ped = jax.random.uniform(k[3], (8, 20, 2), minval=-4.0, maxval=4.0)
    prefs = _prefs()
    explicit = lambda s: (s["progress"] + s["lane"] + s["edges"] + s["comfort"] + s["collision"] + s["contingency"]
                          - s["epistemic"])  # fmt: skip
    terms = _terms(xy, v, a, ped, jnp.full(8, 0.1), prefs, jnp.zeros(8, bool))  # hidden now: sightings tell apart
    for efe_fn in (efe.expected_free_energy, jax.jit(efe.expected_free_energy, static_argnums=1)):
        g, sums = efe_fn(terms, prefs)
        assert all(float(jnp.abs(sums[t]).min()) > 0 for t in preferences.TERMS if t != "contingency")  # every term takes part
        assert float(jnp.abs(sums["contingency"]).max()) > 0
        assert float(sums["contingency"].max()) <= 0.0  # reacting is taken only where it saves
        np.testing.assert_array_equal(np.asarray(g), np.asarray(explicit(sums)))
    assert set(preferences.TERMS) == set(terms) and [t for t, sign in preferences.TERMS.items() if sign < 0] == ["epistemic"]


def test_collision_probability_is_the_same_slab_by_slab_and_whole(monkeypatch):
    """collided_by_step does big blocks one step at a time (cache) and small ones whole: same numbers,
    and the running max makes it "collided by step s" (never decreasing along the horizon)."""
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    ego = jax.random.uniform(k[0], (7, 30, 2), minval=-3.0, maxval=3.0)
    prefs = _prefs()
    peds = features.pedestrian_features(jax.random.uniform(k[1], (50, 28, 2), minval=-3.0, maxval=3.0),
                                   jax.random.uniform(k[2], (50,)) / 50, prefs, ENV)  # fmt: skip
    whole = collision.collided_by_step(ego, peds, prefs, ENV)
    monkeypatch.setattr(collision, "_BLOCK_FLOATS", 0)
    by_slab = collision.collided_by_step(ego, peds, prefs, ENV)
    np.testing.assert_allclose(np.asarray(by_slab), np.asarray(whole), rtol=1e-5, atol=1e-6)
    assert whole.shape == (7, 30) and float(whole.max()) > 0 and bool(jnp.all(jnp.diff(whole, axis=0) >= 0))


def test_candidates_scored_in_chunks_get_the_same_g_and_terms_as_scored_whole(monkeypatch):
    """More than CANDIDATE_CHUNK candidates are scored in chunks (the last one padded): the same G and terms,
    to float rounding, as one evaluation of them all."""
    k = jax.random.split(jax.random.PRNGKey(3), 4)
    acts = jax.random.normal(k[0], (23, 16, 2)) * jnp.array([2.0, 1.0])
    ped_x = 8.0 + jax.random.normal(k[1], (30, 16))
    ped = jnp.stack([ped_x, jax.random.uniform(k[2], (30, 16), minval=-2, maxval=3)], -1)
    seen = jax.random.bernoulli(k[3], 0.5, (30,))

    def score(actions):  # a fresh cost function each call, so that nothing is reused from an earlier trace
        ego = planner.Ego(jnp.array([-5.0, 0.0]), jnp.array([6.0, 0.0]))
        peds = planner.Pedestrians(ped, jnp.full(30, 1 / 30), seen, jnp.ones(30, bool))
        return planner.plan_costs(ego, peds, _prefs(), ENV)(actions)

    g_whole, terms_whole = score(acts)
    monkeypatch.setattr(planner, "CANDIDATE_CHUNK", 5)  # 5 chunks, the last with 2 padded candidates
    g_chunked, terms_chunked = score(acts)
    assert g_chunked.shape == (23,) and float(jnp.ptp(g_whole)) > 1.0
    np.testing.assert_allclose(np.asarray(g_chunked), np.asarray(g_whole), rtol=1e-5, atol=1e-4)
    for name in preferences.TERMS:
        np.testing.assert_allclose(np.asarray(terms_chunked[name]), np.asarray(terms_whole[name]), rtol=1e-5, atol=1e-4)


def test_visibility_entropy_peaks_at_one_half():
    p = jnp.linspace(0, 1, 101)
    h = efe.bernoulli_entropy(p)
    assert int(jnp.argmax(h)) == 50 and float(h[0]) < 1e-5 and abs(float(h[50]) - np.log(2)) < 1e-6


def test_primitives_cycle_from_full_brake_to_full_throttle_and_keep_the_lateral():
    cand = jax.random.normal(jax.random.PRNGKey(0), (12, 6, 2))
    out = planner.with_primitives(cand, 8, ENV)
    levels = np.linspace(ENV.ego_accel_lon_min_mps2, ENV.ego_accel_lon_max_mps2, 4)
    np.testing.assert_allclose(np.asarray(out[1:9, :, 0]), np.repeat(np.tile(levels, 2)[:, None], 6, 1), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(out[:, :, 1]), np.asarray(cand[:, :, 1]))
    np.testing.assert_array_equal(np.asarray(out[0]), np.asarray(cand[0]))  # the mean's slot is kept
    np.testing.assert_array_equal(np.asarray(out[9:]), np.asarray(cand[9:]))


def test_primitives_let_the_plan_leave_a_braking_local_optimum():
    # two basins per step: hard braking (local, cost 0) and full throttle (global, cost -1); the warm
    # start sits in the braking basin, the std cannot reach the other one
    def cost(a):
        lon = a[..., 0]
        return jnp.sum(jnp.minimum(jnp.square(lon + 6.0), jnp.square(lon - 3.0) - 1.0), axis=1)

    start = jnp.full((PP.horizon, 2), -6.0).at[:, 1].set(0.0)
    narrow = dict(init_std_lon_mps2=0.5, init_std_lat_mps2=0.1)
    plan = lambda share: planner.plan(jax.random.PRNGKey(2), start, cost, planner.PlannerParams(
        n_policies=64, horizon=PP.horizon, n_elites=8, primitive_share=share, **narrow), ENV)  # fmt: skip
    assert float(plan(0.0).actions_mps2[:, 0].mean()) < -5.0
    assert float(plan(0.125).actions_mps2[:, 0].mean()) > 2.5  # 8 of 64


def test_bad_planner_parameters_are_refused():
    with pytest.raises(ValueError, match="n_elites"):
        planner.PlannerParams(n_policies=10, n_elites=20)
    with pytest.raises(ValueError, match="primitive_share"):
        planner.PlannerParams(primitive_share=0.6)
    assert planner.n_primitives(planner.PlannerParams()) == 16
    assert planner.n_primitives(planner.PlannerParams(n_policies=2, n_elites=1, primitive_share=0.5)) == 1
    with pytest.raises(ValueError, match="temperature"):
        planner.PlannerParams(temperature=0.0)


@pytest.mark.parametrize("horizon", [1, 5, 7])
def test_efe_works_for_horizons_not_divisible_by_the_stride(horizon):
    xy = jnp.zeros((3, horizon, 2))
    ped = jnp.ones((4, horizon, 2))
    terms = _terms(xy, xy, xy, ped, jnp.full(4, 0.25), _prefs(ped_term_stride=2))
    g, _ = efe.expected_free_energy(terms, _prefs())
    assert g.shape == (3,) and bool(jnp.all(jnp.isfinite(g)))


def test_an_eye_that_can_dip_behind_the_truck_is_refused():
    from aifdrive.agents import active_inference

    with pytest.raises(ValueError, match="eye_offset_y_m"):
        active_inference.make_params(make_params("none", eye_offset_y_m=-2.5))


@pytest.fixture(scope="module")
def plan_step_for():
    """plan_step from (0, 0) at 10 m/s against one pedestrian standing in the lane 15 m ahead, as a
    function of its planning weight (one compile)."""
    ped_xy = jnp.broadcast_to(jnp.array([15.0, 0.0]), (1, PP.horizon, 2))
    prefs = _prefs(use_epistemic=False)
    ego = planner.Ego(jnp.zeros(2), jnp.array([10.0, 0.0]), jnp.zeros((PP.horizon, 2)))
    step = jax.jit(lambda w: planner.plan_step(jax.random.PRNGKey(0), ego, planner.Pedestrians(ped_xy, w), PP, prefs, ENV))
    return lambda weight: step(jnp.array([weight]))


def test_plan_step_brakes_for_a_pedestrian_ahead_and_explains_the_plan(plan_step_for):
    there, _, _ = plan_step_for(1.0)
    absent, terms, planned_xy = plan_step_for(0.0)
    assert float(there.actions_mps2[:5, 0].mean()) < -2.0 < float(absent.actions_mps2[:5, 0].mean())
    assert set(terms) == set(preferences.TERMS) and all(t.shape == () for t in terms.values())
    xy, _, _ = planner.rollout_ego(jnp.zeros(2), jnp.array([10.0, 0.0]), absent.actions_mps2[None], ENV)
    np.testing.assert_allclose(np.asarray(planned_xy), np.asarray(xy[0]), rtol=1e-6)


def test_a_hidden_pedestrian_seen_in_time_to_stop_for_costs_less_than_one_seen_too_late():
    """The same candidate (6 m/s down the lane) and a pedestrian who ends up standing in the lane at x = 14 m:
    stepping out early (seen at once, room to brake) or late (seen when the car can no longer stop). Open loop
    both cost the same (the car drives into it either way); observation-aware, the early one costs less, because
    the car will brake once it sees it."""
    n_t = 40
    t = jnp.arange(1, n_t + 1) * ENV.dt_s
    xy = jnp.stack([-2.0 + 6.0 * t, jnp.zeros(n_t)], -1)[None]
    v = jnp.broadcast_to(jnp.array([6.0, 0.0]), (1, n_t, 2))
    a = jnp.zeros_like(v)

    def standing_in_lane_from(t_out_s):  # behind the truck's far corner, then in the lane (hidden before)
        y = jnp.where(t < t_out_s, -4.0, 0.0)
        return jnp.stack([jnp.full(n_t, 14.0), y], -1)[None]

    cost = {}
    for oa in (False, True):
        prefs = _prefs(observation_aware=oa)
        for name, t_out in (("early", 0.3), ("late", 1.9)):
            terms = _terms(xy, v, a, standing_in_lane_from(t_out), jnp.ones(1), prefs, jnp.zeros(1, bool))
            _, sums = efe.expected_free_energy(terms, prefs)
            cost[oa, name] = float(sums["collision"][0] + sums["contingency"][0])
    assert cost[False, "early"] == pytest.approx(cost[False, "late"], rel=0.05)  # open loop: the same risk
    assert cost[True, "early"] < 0.5 * cost[True, "late"]  # seen in time: the reaction avoids most of it
    assert cost[True, "late"] == pytest.approx(cost[False, "late"], rel=0.2)  # seen too late: no help


def test_the_first_step_check_sees_a_runner_cross_the_bumper_between_the_collision_steps():
    """A runner in view crosses just in front of a standing car at 8 m/s: inside the collision distance at the
    first step, 2.4 m across by the first block's last step, where the collision steps alone see nothing.
    The first step is checked as well: it is a collision."""
    n_t = 40
    xy = jnp.zeros((1, n_t, 2))
    v = jnp.zeros((1, n_t, 2))
    front_m = 0.5 * ENV.ego_length_m + 0.5
    ped = jnp.stack([jnp.full(n_t, front_m), 0.8 * jnp.arange(n_t)], -1)[None]
    prefs = _prefs(use_epistemic=False)
    steps = features.strided_steps(n_t, prefs.ped_term_stride)
    standing_still = collision.speed_margin(jnp.zeros(()), prefs)  # the car's soft margin at rest
    at_steps = collision.soft_collision_pairs((xy[0, steps, 0], xy[0, steps, 1]), (ped[0, steps, 0], ped[0, steps, 1]),
                                              prefs, ENV, standing_still)  # fmt: skip
    assert float(at_steps.max()) < 1e-3
    _, sums = efe.expected_free_energy(_terms(xy, v, jnp.zeros_like(v), ped, jnp.ones(1), prefs, jnp.ones(1, bool)), prefs)
    assert float(sums["collision"][0] + sums["contingency"][0]) > 100.0


@pytest.mark.parametrize("ahead_absorbing", [False, True])
def test_the_first_step_check_is_skipped_only_where_it_changes_nothing(ahead_absorbing):
    """``_with_first_step`` skips the first step's o_c when no particle is within reach; one particle at a
    time on a grid round a few candidates' footprints (standing or not), it gives what the max of the
    first step's o_c gives, also just outside and inside the reach."""
    prefs = _prefs(ahead_absorbing=ahead_absorbing)
    ego = jnp.array([[0.0, 0.0], [0.3, 0.4], [-0.2, -0.1]])
    speed = jnp.array([10.0, 2.0, 0.0])
    gx, gy = jnp.meshgrid(jnp.linspace(-12.0, 12.0, 241), jnp.linspace(-9.0, 9.0, 181))  # 0.1 m apart
    ped = jnp.stack([gx.ravel(), gy.ravel()])  # (2, P)
    oc0 = jnp.array([[0.0], [0.2], [0.0]])  # the last step's o_c

    def oc_at(standing):
        def f(ego_xy, ped_xy, s, v):
            args = (ego_xy, ped_xy, prefs, ENV, collision.speed_margin(v, prefs), standing[None])
            if ahead_absorbing:
                return collision.soft_collision_pairs(*args), None
            return collision.soft_collision_split(*args)
        return f

    def both(px, py, standing):
        st = jnp.array([standing])
        f = oc_at(st)
        oc_step = None if ahead_absorbing else oc0
        first = contingency.FirstStep(ego, speed, jnp.array([[px], [py]]), st)
        skip = contingency._with_first_step(oc0, oc_step, first, f, prefs, ENV)
        full = f((ego[:, 0][:, None], ego[:, 1][:, None]), (jnp.array([[px]]), jnp.array([[py]])), 0, speed[:, None])
        full = (jnp.maximum(oc0, full[0]), None if ahead_absorbing else jnp.maximum(oc0, full[1]))
        return skip, full

    for standing in (0.0, 1.0):
        skip, full = jax.vmap(lambda px, py: both(px, py, standing))(ped[0], ped[1])
        for a, b in zip(skip, full):
            if b is not None:
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert float((full[0] > oc0[None]).mean()) > 0.01  # some particles are within reach


@pytest.mark.parametrize("point_mass", [False, True])
def test_the_reaction_brakes_exactly_as_the_world_does(point_mass):
    """contingency.braked_position is the world's ego_step with the strongest brake and no lateral action, in
    closed form: heading limit (lateral speed held until the speed takes it down; held throughout for the
    point-mass ego) and road edges included."""
    env = ENV.replace(ego_point_mass=point_mass)
    k = jax.random.split(jax.random.PRNGKey(3), 3)
    vx0 = jax.random.uniform(k[0], (200,), maxval=14.0).at[:3].set(jnp.array([0.0, 6.0, 0.6]))
    vy_max = 3.0 if point_mass else jnp.minimum(3.0, vx0 * jnp.tan(env.ego_heading_max_rad))
    vy0 = (jax.random.uniform(k[1], (200,), minval=-1.0, maxval=1.0) * vy_max).at[3].set(0.0)
    y0 = jax.random.uniform(k[2], (200,), minval=-0.7, maxval=4.2)
    xy, v = jnp.stack([jnp.zeros(200), y0], -1), jnp.stack([vx0, vy0], -1)
    brake = jnp.broadcast_to(jnp.array([env.ego_accel_lon_min_mps2, 0.0]), (200, 2))
    for j in range(1, 31):
        xy, v, _ = scenario.ego_step(xy, v, brake, env)
        bx, by = contingency.braked_position(0.0, y0, vx0, vy0, float(j), env)
        np.testing.assert_allclose(np.asarray(bx), np.asarray(xy[:, 0]), atol=1e-4)
        np.testing.assert_allclose(np.asarray(by), np.asarray(xy[:, 1]), atol=1e-4)


def test_the_speed_margin_is_full_when_off_and_shrinks_with_the_speed_below_its_speed():
    off, on = _prefs(margin_speed_mps=0.0), _prefs(margin_speed_mps=10.0)
    speeds = jnp.array([0.0, 2.5, 5.0, 10.0, 14.0])
    np.testing.assert_array_equal(np.asarray(collision.speed_margin(speeds, off)), np.full(5, off.safety_margin_m))
    np.testing.assert_allclose(np.asarray(collision.speed_margin(speeds, on)), [0.0, 0.25, 0.5, 1.0, 1.0], atol=1e-7)


@pytest.mark.parametrize("speed_mps", [2.0, 10.0])
def test_a_speed_margin_frees_a_crawl_past_a_standing_pedestrian_but_not_a_fast_one(speed_mps):
    """The ego passes a pedestrian standing in view 1.5 m beside its footprint's path (inside the 1 m soft
    margin, outside the 1 m collision distance). At a crawl the speed margin charges (almost) nothing for it;
    at 10 m/s it charges the full margin, as without it."""
    n_t = 40
    t = jnp.arange(1, n_t + 1) * ENV.dt_s
    xy = jnp.stack([10.0 - 0.5 * speed_mps * n_t * ENV.dt_s + speed_mps * t, jnp.zeros(n_t)], -1)[None]
    v = jnp.broadcast_to(jnp.array([speed_mps, 0.0]), (1, n_t, 2))
    ped = jnp.broadcast_to(jnp.array([10.0, -(0.5 * ENV.ego_width_m + ENV.collision_dist_m + 0.5)]), (1, n_t, 2))
    cost = {}
    for v_ref in (0.0, 10.0):
        prefs = _prefs(margin_speed_mps=v_ref, use_epistemic=False)
        _, sums = efe.expected_free_energy(_terms(xy, v, jnp.zeros_like(v), ped, jnp.ones(1), prefs, jnp.ones(1, bool)), prefs)
        cost[v_ref] = float(sums["collision"][0] + sums["contingency"][0])
    assert cost[0.0] > 100.0  # half a collision, absorbing: the near pass is dear without the speed margin
    if speed_mps < 5.0:
        assert cost[10.0] < 0.05 * cost[0.0]
    else:
        assert cost[10.0] == pytest.approx(cost[0.0], rel=1e-6)


def test_the_ahead_margin_keeps_the_car_back_from_a_pedestrian_standing_in_its_path_only():
    """With the speed margin, a pedestrian standing 3 m ahead of the bumper in the car's path is inside a 4 m
    ahead margin, one 3 m beside the path is not, and one crossing the path 3 m ahead is not either."""
    prefs = _prefs(margin_speed_mps=10.0, ahead_margin_m=4.0)
    front_gap = 0.5 * ENV.ego_length_m + 3.0
    at = lambda y, standing: float(collision.soft_collision_pairs((0.0, 0.0), (front_gap, y), prefs, ENV, 0.1, standing))
    assert at(0.0, 1.0) == pytest.approx((ENV.collision_dist_m + 4.0 - 3.0) / 4.0)
    assert at(0.0, 0.0) == 0.0  # a walker there: the speed's margin (0.1 m)
    assert at(0.5 * ENV.ego_width_m + ENV.collision_dist_m, 1.0) == 0.0
    walk = jnp.stack([jnp.zeros(10), 0.3 * jnp.arange(10)], -1)  # (S_c, 2): 1.5 m/s across at stride 4
    np.testing.assert_array_equal(np.asarray(features.standing_blocks(walk[:, 1:] * 0.0, 4, 0.5, ENV)), 1.0)
    np.testing.assert_array_equal(np.asarray(features.standing_blocks(walk[:, 1:], 4, 0.5, ENV)), 0.0)


def test_lateral_primitives_steer_the_point_mass_ego_to_each_target():
    env = ENV.replace(ego_point_mass=True)
    lat = planner.lateral_primitives(0.0, 0.0, 60, env)  # (4, T)
    actions = jnp.stack([jnp.zeros_like(lat), lat], -1)
    xy, v, _ = planner.rollout_ego(jnp.zeros(2), jnp.zeros(2), actions, env)
    np.testing.assert_allclose(np.asarray(xy[:, -1, 1]), np.asarray(planner.lateral_targets_m(env)), atol=0.05)
    np.testing.assert_allclose(np.asarray(xy[:, -1, 0]), 0.0)  # sideways only: no longitudinal action
    assert float(jnp.abs(lat).max()) <= env.ego_accel_lat_max_mps2


def test_the_lateral_primitives_fill_their_slots_with_every_target_at_every_longitudinal_level():
    pp = planner.PlannerParams(lateral_primitive_share=0.16)
    assert planner.n_primitives(pp) == 16 and planner.n_lateral_primitives(pp) == 16
    assert planner.n_lateral_primitives(planner.PlannerParams(lateral_primitive_share=0.0)) == 0
    lat = jnp.arange(4.0)[:, None] * jnp.ones((4, 10))  # profile i is the constant i
    cand = jnp.full((40, 10, 2), 9.0)
    lon = planner.primitive_lon_profiles(0.0, planner.PlannerParams(horizon=10, crawl_speed_mps=0.0), ENV)
    out = np.asarray(planner.with_lateral_primitives(cand, 17, 16, lat, lon))
    np.testing.assert_array_equal(out[:17], 9.0)
    np.testing.assert_array_equal(out[33:], 9.0)
    pairs = {(round(float(out[i, 0, 0]), 4), float(out[i, 0, 1])) for i in range(17, 33)}
    levels = np.linspace(ENV.ego_accel_lon_min_mps2, ENV.ego_accel_lon_max_mps2, 4)
    assert pairs == {(round(float(lon), 4), float(t)) for lon in levels for t in range(4)}


@pytest.mark.parametrize("absorbing", [True, False])
def test_only_a_step_by_step_ahead_margin_pays_the_ego_for_leaving_it(absorbing):
    """The ego stands 2 m behind a pedestrian who stands in its path, inside the 4 m ahead margin. Sliding
    3 m aside (the point-mass ego, at rest) leaves the margin: with the ahead margin absorbing, the o_c it
    already has is counted over the whole horizon either way, so leaving earns (almost) nothing; priced
    step by step, leaving costs less than staying."""
    env = ENV.replace(ego_point_mass=True)
    n_t = 40
    ped_x = 0.5 * env.ego_length_m + 2.0
    ped = jnp.broadcast_to(jnp.array([ped_x, 0.0]), (1, n_t, 2))
    lat = planner.lateral_primitives(0.0, 0.0, n_t, env)[3]  # to the highest target
    acts = jnp.stack([jnp.zeros((2, n_t)), jnp.stack([jnp.zeros(n_t), lat])], -1)  # stay, slide aside
    xy, v, a = planner.rollout_ego(jnp.zeros(2), jnp.zeros(2), acts, env)
    prefs = _prefs(ahead_absorbing=absorbing, use_epistemic=False)
    terms = efe.step_terms(xy, v, a, features.pedestrian_features(ped, jnp.ones(1), prefs, env, jnp.ones(1, bool)), prefs, env)
    _, sums = efe.expected_free_energy(terms, prefs)
    risk = np.asarray(sums["collision"] + sums["contingency"])
    assert risk[0] > 50.0  # standing inside the ahead margin is dear either way
    if absorbing:
        assert risk[1] > 0.9 * risk[0]
    else:
        assert risk[1] < 0.5 * risk[0]


def test_the_lane_term_lapses_only_behind_a_pedestrian_standing_in_the_ego_lane():
    """``lane_free_ahead_m``: a standing particle 10 m ahead in the ego lane frees the lane term for a car behind
    it (and beside it), not once the car is past it, and not for a pedestrian standing beyond the lane line."""
    prefs = _prefs(lane_free_ahead_m=15.0, use_epistemic=False)
    n_t = 8
    ego = jnp.stack([jnp.array([0.0, 10.0, 20.0])[:, None] * jnp.ones((3, n_t)), jnp.full((3, n_t), 3.0)], -1)
    stand = lambda y: jnp.broadcast_to(jnp.array([10.0, y]), (1, n_t, 2))
    in_lane = efe.lane_blocked(ego, features.pedestrian_features(stand(0.5), jnp.ones(1), prefs, ENV), prefs, ENV)
    np.testing.assert_allclose(np.asarray(in_lane[:, -1]), [1.0, 1.0, 0.0])  # behind, beside, past (10 m on)
    beyond = efe.lane_blocked(ego, features.pedestrian_features(stand(2.5), jnp.ones(1), prefs, ENV), prefs, ENV)
    np.testing.assert_array_equal(np.asarray(beyond), 0.0)
    v, a = jnp.zeros_like(ego), jnp.zeros_like(ego)
    peds = features.pedestrian_features(stand(0.5), jnp.ones(1), prefs, ENV)
    lane = np.asarray(efe.step_terms(ego, v, a, peds, prefs, ENV)["lane"][:, -1])
    never = _prefs(lane_free_ahead_m=0.0, use_epistemic=False)
    lane_never = np.asarray(efe.step_terms(ego, v, a, peds, never, ENV)["lane"][:, -1])
    assert lane[0] == 0.0 and lane[2] == pytest.approx(lane_never[2]) and lane_never[0] == pytest.approx(4.5)


@pytest.mark.parametrize("flat", [False, True])
def test_a_flat_stand_off_makes_sliding_across_in_front_cost_no_more_than_staying(flat):
    """The car stands 2 m behind a standing pedestrian, laterally overlapping it by 0.2 m (dy = 0.8 m of footprint
    gap). With the blended ahead margin the stand-off grows as the car slides across in front (dy -> 0), so the
    car stays; with ``standoff_flat`` it is the same across the pedestrian's path, and 0 once clear of it."""
    prefs = _prefs(ahead_absorbing=False, standoff_flat=flat)
    ped_x, half_w = 0.5 * ENV.ego_length_m + 2.0, 0.5 * ENV.ego_width_m
    stand_off = lambda dy: float(collision.soft_collision_split((0.0, 0.0), (ped_x, half_w + dy), prefs, ENV, 0.0, 1.0)[1])
    if flat:
        expected = (ENV.collision_dist_m + 4.0 - 2.0) / 4.0
        assert stand_off(0.0) == pytest.approx(stand_off(0.7)) == pytest.approx(expected)
    else:
        assert stand_off(0.0) > stand_off(0.7) + 0.2
    assert stand_off(ENV.collision_dist_m) == 0.0


def test_the_crawl_profile_takes_the_ego_to_its_speed_and_holds_it():
    a = planner.crawl_profile(jnp.array(0.0), 2.0, 40, ENV)
    v = np.cumsum(np.asarray(a)) * ENV.dt_s
    assert abs(v[-1] - 2.0) < 0.01 and v.max() < 2.01 and float(jnp.abs(a).max()) <= ENV.ego_accel_lon_max_mps2
    pp = planner.PlannerParams(lateral_primitive_share=0.16, crawl_speed_mps=2.0)
    lon = np.asarray(planner.primitive_lon_profiles(jnp.array(0.0), pp, ENV))
    np.testing.assert_array_equal(lon[1], np.asarray(a))  # the half brake's slot
    levels = np.linspace(ENV.ego_accel_lon_min_mps2, ENV.ego_accel_lon_max_mps2, 4)
    np.testing.assert_allclose(lon[[0, 2, 3]], np.broadcast_to(levels[[0, 2, 3], None], (3, 40)), atol=1e-6)
    off = np.asarray(planner.primitive_lon_profiles(jnp.array(0.0), planner.PlannerParams(crawl_speed_mps=0.0), ENV))
    np.testing.assert_allclose(off, np.broadcast_to(levels[:, None], (4, 40)), atol=1e-6)
