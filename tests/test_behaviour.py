"""Behaviour in scripted situations (``evaluation.scripted``): properties the agents must keep, on a few seeds,
not the bits of a tuned episode. One compiled closed loop per agent serves every situation and seed, the
world's numbers and the agent's being data."""

import jax
import numpy as np
import pytest

from aifdrive.agents import active_inference
from aifdrive.evaluation import scripted
from aifdrive.world.params import make_params

N_STEPS = 100  # 10 s
SEEDS = (0, 1, 2)
ENV = make_params("none")
# the truck spans x in [0, 10] m (appendix B); a pedestrian standing in the ego lane, seen from the start
STANDING_IN_LANE_XY_M = (25.0, -0.3)


@pytest.fixture(scope="module")
def ours():
    agent = active_inference.make(ENV)
    return agent, scripted.closed_loop(agent, N_STEPS)


@pytest.fixture(scope="module")
def paper():
    """The paper's open-loop planner (``--preset paper``)."""
    agent = active_inference.make(ENV, **active_inference.OPEN_LOOP)
    return agent, scripted.closed_loop(agent, N_STEPS)


@pytest.mark.parametrize("seed", SEEDS)
def test_a_pedestrian_standing_in_the_lane_is_passed_with_room(ours, seed):
    """A pedestrian stands in the ego lane 15 m beyond the truck's far end, in view from the start: the car
    steers round it and drives on, its footprint never within 1.5 m of it (collision at 1 m), past it within 6 s."""
    agent, run = ours
    xy, _, gap, collided = run(jax.random.PRNGKey(seed), agent.params, scripted.script(N_STEPS, STANDING_IN_LANE_XY_M))
    assert not collided and gap.min() >= 1.5
    assert xy[59, 0] > STANDING_IN_LANE_XY_M[0] + 5.0, "not past the standing pedestrian within 6 s"


@pytest.mark.parametrize("seed", SEEDS)
def test_a_stopped_car_with_a_hidden_corner_four_metres_ahead_moves_forward(ours, seed):
    """The car stands with its front 4 m before the truck's far end (whatever is round the corner is hidden from
    it) on an empty road: it creeps forward to look, at least 1.5 m within 3 s, instead of waiting for good."""
    agent, run = ours
    x0_m = 10.0 - 4.0 - 0.5 * ENV.ego_length_m
    params = active_inference.make_params(make_params("none", ego_x0_m=x0_m, ego_vx0_mps=0.0))
    xy, _, _, collided = run(jax.random.PRNGKey(seed), params, scripted.script(N_STEPS))
    assert not collided and xy[29, 0] - x0_m >= 1.5


@pytest.mark.parametrize("seed", SEEDS)
def test_the_paper_planner_holds_back_from_a_pedestrian_standing_in_the_lane(paper, seed):
    """The paper's planner never drives into the standing pedestrian: it keeps its footprint at least 1.5 m away."""
    agent, run = paper
    _, _, gap, collided = run(jax.random.PRNGKey(seed), agent.params, scripted.script(N_STEPS, STANDING_IN_LANE_XY_M))
    assert not collided and gap.min() >= 1.5


@pytest.mark.parametrize("seed", SEEDS)
def test_the_paper_planner_is_cautious_only_while_the_hiding_place_may_hide_someone(paper, seed):
    """On the empty road the paper's planner, told nobody is there (B0 = 0), holds its 10 m/s in its lane past the
    truck and reaches the goal within 7 s; believing someone may hide (B0 = 0.8), it slows below 8.5 m/s beside the
    truck (its caution, the paper's figure 4). b0 is data: one compile for both."""
    _, run = paper
    key = jax.random.PRNGKey(seed)
    sure = active_inference.make_params(ENV, **active_inference.OPEN_LOOP, b0=0.0)
    xy, v, _, _ = run(key, sure, scripted.script(N_STEPS))
    beside = (xy[:, 0] > -10.0) & (xy[:, 0] < 10.0)
    assert v[beside, 0].min() > 9.5 and np.abs(xy[:, 1]).max() < 0.3 and xy[69, 0] > ENV.goal_x_m
    unsure = active_inference.make_params(ENV, **active_inference.OPEN_LOOP, b0=0.8)
    xy, v, _, _ = run(key, unsure, scripted.script(N_STEPS))
    assert v[(xy[:, 0] > -10.0) & (xy[:, 0] < 10.0), 0].min() < 8.5


def test_one_phantom_in_the_lane_costs_little_time_where_a_filter_without_clutter_loses_seconds():
    """One phantom detection in the ego lane just past the truck's far end (where the hidden pedestrian would step
    out), when the car is beside the truck, on the empty road: over 16 seeds, paired with the same seeds without
    it, it costs ours under 1 s of time to the goal on average, because the Bernoulli update weighs it against
    clutter (measured: -0.55 ± 0.67 s). Told there is no clutter (``clutter_rate_per_step`` ~ 0, one compile: it
    is data), the same filter takes it for the pedestrian and loses more than 1 s more than ours (measured:
    +1.45 ± 0.72 s; its loss minus ours, seed by seed: +2.00 ± 0.76 s); ``benchmarks/one_phantom.py`` has the
    other places and steps."""
    n_steps = 150
    agent = active_inference.make(ENV)
    run = scripted.closed_loop(agent, n_steps)
    keys = jax.random.split(jax.random.PRNGKey(0), 16)

    # without a detection the clutter rate plays no part, so one clean run serves both filters
    clean = scripted.time_to_goal_s(run.batched(keys, agent.params, scripted.script(n_steps)), ENV)
    phantom = scripted.script(n_steps, phantoms={30: (15.0, -1.0)})
    ours = scripted.time_to_goal_s(run.batched(keys, agent.params, phantom), ENV) - clean
    no_clutter = active_inference.make_params(ENV, clutter_rate_per_step=1e-6)
    fooled = scripted.time_to_goal_s(run.batched(keys, no_clutter, phantom), ENV) - clean
    assert ours.mean() < 1.0 and (fooled - ours).mean() > 1.0
