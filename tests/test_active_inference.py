"""The active-inference agent: purity, determinism, hypothesis injection kept out of the belief, switches."""

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.agents import active_inference, belief as belief_lib, hypotheses, preferences
from aifdrive.evaluation import rollout
from aifdrive.world import scenario
from aifdrive.world.params import make_params

SMALL = dict(n_particles=32, n_policies=32, n_elites=4)
ENV = make_params("sudden_appearance")


def _rollout(key, bel, maneuver, onset_s, horizon, hp, bp, env, seen_now, settled=False):
    """``hypotheses.rollout_particles`` of ``maneuver_speeds``: positions (N, T, 2)."""
    speeds = hypotheses.maneuver_speeds(key, bel, hypotheses.Imagined(maneuver, onset_s, seen_now, settled), hp)
    return hypotheses.rollout_particles(bel, speeds, horizon, bp, env)


@pytest.fixture(scope="module")
def agent():
    return active_inference.make(ENV, **SMALL)


@pytest.fixture(scope="module")
def act(agent):
    return jax.jit(agent.act)


@pytest.fixture(scope="module")
def first_step(agent, act):
    key = jax.random.PRNGKey(3)
    obs, _ = scenario.reset(key, ENV)
    state = agent.init(key, agent.params)
    return key, obs, state, act(key, state, obs, agent.params)


def test_act_is_deterministic_for_a_fixed_key(agent, act, first_step):
    key, obs, state, (a1, s1, i1) = first_step
    a2, s2, i2 = act(key, state, obs, agent.params)
    np.testing.assert_array_equal(np.asarray(a1), np.asarray(a2))
    for x, y in zip(jax.tree.leaves(s1), jax.tree.leaves(s2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_action_within_the_ego_limits(first_step):
    a = np.asarray(first_step[3][0])
    assert a.shape == (2,) and ENV.ego_accel_lon_min_mps2 <= a[0] <= ENV.ego_accel_lon_max_mps2
    assert abs(a[1]) <= ENV.ego_accel_lat_max_mps2


def test_injected_hypotheses_never_leak_into_the_belief(agent, first_step):
    key, obs, state, (_, new_state, info) = first_step
    # the belief the agent keeps is exactly the filter's update: planning touched nothing
    k_upd = jax.random.split(key, 4)[0]
    expected = jax.jit(belief_lib.update)(k_upd, state.belief, obs, agent.params.env, agent.params.belief)
    for x, y in zip(jax.tree.leaves(new_state.belief), jax.tree.leaves(expected)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    n_injected = int(np.sum(np.asarray(info["maneuver"]) != hypotheses.NORMAL))
    assert n_injected == round(agent.params.hyp.rho_h * SMALL["n_particles"])


def test_info_explains_the_decision(agent, first_step):
    info = first_step[3][2]
    assert abs(float(info["presence_belief"]) - agent.params.belief.b0) < 0.05
    assert info["particles_xy"].shape == (SMALL["n_particles"], 2)
    assert info["planned_xy"].shape == (agent.params.planner.horizon, 2)
    assert all(info[f"efe_{t}"].shape == () for t in preferences.TERMS)
    assert float(info["efe_progress"]) > 0 and float(info["efe_epistemic"]) > 0  # the hiding place is unresolved


@pytest.mark.parametrize(
    "override, check",
    [
        (dict(rho_h=0.0), lambda i: np.all(np.asarray(i["maneuver"]) == hypotheses.NORMAL)),
        (dict(use_hypothesis_injection=False), lambda i: np.all(np.asarray(i["maneuver"]) == hypotheses.NORMAL)),
        (dict(use_epistemic=False), lambda i: float(i["efe_epistemic"]) == 0.0),
        (dict(b0=0.0), lambda i: float(i["presence_belief"]) == 0.0 and float(i["efe_collision"]) < 1e-3),
    ],
)
def test_switches_change_what_they_claim(act, first_step, override, check):
    # the parameters are arguments of the compiled act: rho_h and b0 reuse its compile, the static
    # switches retrace
    key, obs, _, (_, _, default_info) = first_step
    agent = active_inference.make(ENV, **SMALL, **override)
    _, _, info = act(key, agent.init(key, agent.params), obs, agent.params)
    assert check(info) and not check(default_info)


def test_surge_darts_out_from_hiding_speeds_up_a_walker_and_freezes_one_seen_standing():
    hp = hypotheses.HypothesisParams()
    vy = jnp.array([0.0, 0.0, 1.5, -1.5, 1.5])
    seen = jnp.array([False, True, True, True, False])
    np.testing.assert_allclose(np.asarray(hypotheses.surge_speed(vy, seen, hp)), [8.0, 0.0, 8.0, -8.0, 8.0])
    literal = hypotheses.HypothesisParams(seen_standing_surge=True)
    assert float(hypotheses.surge_speed(vy, seen, literal)[1]) == 8.0


def test_with_surge_until_settled_a_standing_pedestrian_in_view_may_dart_out_until_it_has_settled():
    vy, seen = jnp.zeros(2), jnp.array([True, False])
    until = hypotheses.HypothesisParams(surge_until_settled=True)
    np.testing.assert_allclose(np.asarray(hypotheses.surge_speed(vy, seen, until, settled=False)), [8.0, 8.0])
    np.testing.assert_allclose(np.asarray(hypotheses.surge_speed(vy, seen, until, settled=True)), [0.0, 8.0])
    at_once = hypotheses.HypothesisParams(surge_until_settled=False)  # it freezes as soon as it is seen standing
    np.testing.assert_allclose(np.asarray(hypotheses.surge_speed(vy, seen, at_once, settled=False)), [0.0, 8.0])


def test_a_settled_pedestrian_in_view_does_not_walk_back_now_unless_settled_reverse():
    """Reverse of standing particles: in view and settled it freezes; hidden, or not settled yet, it walks back
    towards the kerb at reverse_speed_mps (the turning-back pedestrian pauses only an instant)."""
    n = 3
    mean = jnp.array([[12.0, 0.5, 0.0, 0.0]] * n)
    bel = belief_lib.Belief(jnp.full(n, -jnp.log(n)), jnp.ones(n), mean, jnp.broadcast_to(jnp.eye(4), (n, 4, 4)),
                            mean, jnp.zeros(n, bool), jnp.full(n, 1.5))  # fmt: skip
    man = jnp.full(n, hypotheses.REVERSE, jnp.int32)
    seen = jnp.array([True, True, False])
    bp, env = belief_lib.BeliefParams(), make_params("sudden_stop")

    def moved_y(settled, hp):
        xy = _rollout(jax.random.PRNGKey(0), bel, man, jnp.zeros(n), 10, hp, bp, env, seen, settled)
        return np.asarray(xy[:, -1, 1] - mean[:, 1])

    hp = hypotheses.HypothesisParams()
    settled, fresh = moved_y(jnp.array(True), hp), moved_y(jnp.array(False), hp)
    assert abs(settled[0]) < 1e-6 and settled[2] < -0.5  # in view: frozen; hidden: walks back
    assert np.all(fresh < -0.5)
    assert np.all(moved_y(jnp.array(True), hypotheses.HypothesisParams(settled_reverse=True)) < -0.5)


def _reverse_y(hp, seen: bool, vy_mps: float = 6.0):
    """y (T = 30,) of a Reverse that starts now, over 3 s, for a particle crossing at ``vy_mps`` (6 m/s: running
    across) from y = 3 m."""
    n = 2
    mean = jnp.array([[12.0, 3.0, 0.0, vy_mps]] * n)
    bel = belief_lib.Belief(jnp.full(n, -jnp.log(n)), jnp.ones(n), mean, jnp.broadcast_to(jnp.eye(4), (n, 4, 4)),
                            mean, jnp.ones(n, bool), jnp.full(n, vy_mps))  # fmt: skip
    man = jnp.full(n, hypotheses.REVERSE, jnp.int32)
    xy = _rollout(jax.random.PRNGKey(0), bel, man, jnp.zeros(n), 30, hp, belief_lib.BeliefParams(),
                                      make_params("random"), jnp.full(n, seen), jnp.array(False))  # fmt: skip
    return np.asarray(xy[0, :, 1])


def test_a_particle_that_turns_back_walks_back_at_its_own_speed():
    """A Reverse of a particle crossing at 6 m/s comes back at its own speed: after 3 s it is moving back at
    about 6 m/s (no cap from this world's walking speeds)."""
    y = _reverse_y(hypotheses.HypothesisParams(runner_speed_mps=0.0), True)  # a runner in view may turn back
    assert 5.4 < float(y[-11] - y[-1]) <= 6.0 + 1e-5  # m/s over the last second, towards the kerb


def test_a_runner_in_view_does_not_turn_back():
    """A pedestrian seen running across at 6 m/s (faster than runner_speed_mps) does not turn back: the Reverse of
    its particles freezes, so they only slow to a stop ahead. Out of view, or with the rule off (0), they walk back."""

    def moved_y(hp, seen):  # over a 3 s rollout whose Reverse starts now
        return float(_reverse_y(hp, seen)[-1] - 3.0)

    assert 0.0 < moved_y(hypotheses.HypothesisParams(), True) < 3.5
    assert moved_y(hypotheses.HypothesisParams(), False) < -3.0
    assert moved_y(hypotheses.HypothesisParams(runner_speed_mps=0.0), True) < -3.0


def test_a_pedestrian_in_view_walking_back_does_not_set_out_again():
    """A pedestrian seen walking back to the kerb at 2 m/s (faster than returner_speed_mps) does not set out again:
    the Reverse of its particles freezes, so they only slow to a stop further back. Out of view, with the rule off
    (0), or stepping back as slowly as a hesitant pedestrian (0.5 m/s), they walk out again."""

    def moved_y(hp, seen, vy_mps=-2.0):  # over a 3 s rollout whose Reverse starts now
        return float(_reverse_y(hp, seen, vy_mps)[-1] - 3.0)

    assert -1.5 < moved_y(hypotheses.HypothesisParams(), True) < -0.5
    assert moved_y(hypotheses.HypothesisParams(), False) > 2.0
    assert moved_y(hypotheses.HypothesisParams(returner_speed_mps=0.0), True) > 2.0
    assert moved_y(hypotheses.HypothesisParams(), True, -0.5) > 0.5


def test_unknown_or_bad_agent_parameters_are_refused():
    with pytest.raises(ValueError, match="unknown agent parameter"):
        active_inference.make(ENV, rho=0.3)
    routed = active_inference.make_params(ENV, particles=64, policies=48, rho_h=0.1)  # aliases and groups
    assert (routed.belief.n_particles, routed.planner.n_policies, routed.hyp.rho_h) == (64, 48, 0.1)
    with pytest.raises(ValueError, match="rho_h"):
        active_inference.make(ENV, rho_h=1.5)
    with pytest.raises(ValueError, match="b0"):
        active_inference.make(ENV, b0=-0.1)


@pytest.fixture(scope="module")
def empty_road_speeds():
    """Speed profiles on the empty road (the hiding place is empty) with B0 = 0.8 and B0 = 0, at the
    paper's M = N = 100 (caution is a property of the full-size planner)."""
    env = make_params("none")
    agent = active_inference.make(env)
    # b0 is a traced parameter: one compile for both
    run = jax.jit(lambda k, params: rollout.episode(k, agent._replace(params=params), env, keep_info=False))
    out = {}
    for b0 in (0.8, 0.0):
        ep = run(jax.random.PRNGKey(0), active_inference.make_params(env, b0=b0))
        out[b0] = (np.asarray(ep.state.ego_xy_m[:, 0]), np.asarray(ep.state.ego_v_mps[:, 0]), np.asarray(ep.alive))
    return out


def test_slows_before_the_truck_while_the_hiding_place_is_unresolved(empty_road_speeds):
    x, v, alive = empty_road_speeds[0.8]
    before = v[(x > -5) & (x < 5) & alive]
    assert before.min() < 8.5, "no caution while the hiding place is unresolved"


def test_recovers_speed_once_the_hiding_place_is_resolved(empty_road_speeds):
    x, v, alive = empty_road_speeds[0.8]
    assert alive.sum() < 120, "it should reach the goal well within the episode"
    assert v[(x > 30) & alive].max() > 8.0, "speed not recovered after passing the truck"


def test_zero_presence_belief_is_less_cautious(empty_road_speeds):
    x8, v8, a8 = empty_road_speeds[0.8]
    x0, v0, a0 = empty_road_speeds[0.0]
    near = lambda x, v, a: v[(x > -10) & (x < 10) & a].min()
    assert near(x0, v0, a0) > near(x8, v8, a8) + 1.0



def _standing_rollout_y(settled, hp, vy=0.3):
    """Lateral displacement over 2 s of three normal standing particles in view moving at ``vy`` in the filter."""
    n = 3
    mean = jnp.array([[12.0, 0.5, 0.0, vy]] * n)
    bel = belief_lib.Belief(jnp.full(n, -jnp.log(n)), jnp.ones(n), mean, jnp.broadcast_to(jnp.eye(4), (n, 4, 4)),
                            mean, jnp.zeros(n, bool), jnp.full(n, 1.5))  # fmt: skip
    man = jnp.full(n, hypotheses.NORMAL, jnp.int32)
    xy = _rollout(jax.random.PRNGKey(0), bel, man, jnp.zeros(n), 20, hp, belief_lib.BeliefParams(),
                                      make_params("sudden_stop"), jnp.ones(n, bool), jnp.array(settled))  # fmt: skip
    return np.asarray(xy[:, -1, 1] - mean[:, 1])


def test_a_settled_pedestrian_starts_to_cross_at_the_settled_rollout_hazard():
    hp = hypotheses.HypothesisParams(rollout_hazard_per_s=100.0, settled_rollout_factor=0.0)
    assert np.all(_standing_rollout_y(False, hp, vy=0.0) > 1.0)  # not settled: all start at once
    np.testing.assert_allclose(_standing_rollout_y(True, hp, vy=0.0), 0.0, atol=1e-6)  # settled: none


def test_with_standing_rollout_stands_a_standing_particle_does_not_drift():
    """A standing particle's filtered velocity (0.3 m/s, noise on a pedestrian who stands) relaxes to rest over
    the rollout (about 0.3 m/s x 0.5 s), as the filter's standing model does; with the option off it is held
    (0.6 m in 2 s)."""
    hp = hypotheses.HypothesisParams(settled_rollout_factor=0.0, rollout_hazard_per_s=0.0,
                                     standing_rollout_stands=False)  # fmt: skip
    stands = hypotheses.HypothesisParams(settled_rollout_factor=0.0, rollout_hazard_per_s=0.0)
    np.testing.assert_allclose(_standing_rollout_y(True, hp), 0.6, atol=1e-4)
    np.testing.assert_allclose(_standing_rollout_y(True, stands), 0.15, atol=0.01)
    np.testing.assert_allclose(_standing_rollout_y(False, stands), 0.15, atol=0.01)  # settled or not
