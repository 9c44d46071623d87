"""Behaviour in scripted situations: properties the agents must keep, on a few seeds, not the bits of a tuned
episode. The situation is a script (where a pedestrian stands, whether it exists, a phantom detection), fed to
the agent as its observations while the ego moves as the world moves it (``scenario.ego_step``); one compiled
closed loop per agent serves every situation and seed, the world's numbers and the agent's being data."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.agents import active_inference
from aifdrive.world import geometry, scenario
from aifdrive.world.params import make_params

N_STEPS = 100  # 10 s
SEEDS = (0, 1, 2)
ENV = make_params("none")
# the truck spans x in [0, 10] m (appendix B); a pedestrian standing in the ego lane, seen from the start
STANDING_IN_LANE_XY_M = (25.0, -0.3)


def _driver(agent):
    """run(key, params, ped_xy (T, 2), ped_exists (T,)) -> ego xy (T, 2), ego v (T, 2), footprint gap to the
    pedestrian (T,) (inf where none), collided () bool, as NumPy arrays: the agent's closed loop against a scripted pedestrian, seen
    wherever it is in view."""

    def run(key, params, ped_xy, ped_exists):
        env = params.env

        def body(carry, t):
            st, xy, v, a, collided = carry
            seen = ped_exists[t] & scenario.visible(xy, ped_xy[t], env)
            obs = jnp.concatenate([xy, v, a, seen[None].astype(jnp.float32), ped_xy[t], collided[None].astype(jnp.float32)])
            action, st, _ = agent.act(jax.random.fold_in(key, t), st, obs, params)
            xy, v, a = scenario.ego_step(xy, v, action, env)
            gap = jnp.where(ped_exists[t], geometry.point_box_distance(ped_xy[t], xy, scenario.ego_size(env)), jnp.inf)
            return (st, xy, v, a, collided | (gap < env.collision_dist_m)), (xy, v, gap)

        start = (jnp.array([env.ego_x0_m, env.ego_y0_m]), jnp.array([env.ego_vx0_mps, env.ego_vy0_mps]))
        carry = (agent.init(key, params), *start, jnp.zeros(2), jnp.array(False))
        (*_, collided), (xy, v, gap) = jax.lax.scan(body, carry, jnp.arange(N_STEPS))
        return xy, v, gap, collided

    compiled = jax.jit(run)
    return lambda *args: tuple(np.asarray(x) for x in compiled(*args))


def _script(ped_xy_m=None):
    """(ped_xy (T, 2), ped_exists (T,)): a pedestrian standing at ``ped_xy_m`` all along, or none."""
    if ped_xy_m is None:
        return jnp.zeros((N_STEPS, 2)), jnp.zeros(N_STEPS, bool)
    return jnp.broadcast_to(jnp.asarray(ped_xy_m, jnp.float32), (N_STEPS, 2)), jnp.ones(N_STEPS, bool)


@pytest.fixture(scope="module")
def ours():
    agent = active_inference.make(ENV)
    return agent, _driver(agent)


@pytest.fixture(scope="module")
def paper():
    """The paper's open-loop planner (``--preset paper``)."""
    agent = active_inference.make(ENV, **active_inference.OPEN_LOOP)
    return agent, _driver(agent)


@pytest.mark.parametrize("seed", SEEDS)
def test_a_pedestrian_standing_in_the_lane_is_passed_with_room(ours, seed):
    """A pedestrian stands in the ego lane 25 m beyond the truck's near end, in view from the start: the car
    steers round it and drives on, its footprint never within 1.5 m of it (collision at 1 m), past it within 6 s."""
    agent, run = ours
    xy, _, gap, collided = run(jax.random.PRNGKey(seed), agent.params, *_script(STANDING_IN_LANE_XY_M))
    assert not collided and gap.min() >= 1.5
    assert xy[59, 0] > STANDING_IN_LANE_XY_M[0] + 5.0, "not past the standing pedestrian within 6 s"


@pytest.mark.parametrize("seed", SEEDS)
def test_a_stopped_car_with_a_hidden_corner_four_metres_ahead_moves_forward(ours, seed):
    """The car stands with its front 4 m before the truck's far end (whatever is round the corner is hidden from
    it) on an empty road: it creeps forward to look, at least 1.5 m within 3 s, instead of waiting for good."""
    agent, run = ours
    x0_m = 10.0 - 4.0 - 0.5 * ENV.ego_length_m
    params = active_inference.make_params(make_params("none", ego_x0_m=x0_m, ego_vx0_mps=0.0))
    xy, _, _, collided = run(jax.random.PRNGKey(seed), params, *_script())
    assert not collided and xy[29, 0] - x0_m >= 1.5


@pytest.mark.parametrize("seed", SEEDS)
def test_the_paper_planner_holds_back_from_a_pedestrian_standing_in_the_lane(paper, seed):
    """The paper's planner never drives into the standing pedestrian: it keeps its footprint at least 1.5 m away."""
    agent, run = paper
    _, _, gap, collided = run(jax.random.PRNGKey(seed), agent.params, *_script(STANDING_IN_LANE_XY_M))
    assert not collided and gap.min() >= 1.5


@pytest.mark.parametrize("seed", SEEDS)
def test_the_paper_planner_is_cautious_only_while_the_hiding_place_may_hide_someone(paper, seed):
    """On the empty road the paper's planner, told nobody is there (B0 = 0), holds its 10 m/s in its lane past the
    truck and reaches the goal within 7 s; believing someone may hide (B0 = 0.8), it slows below 8.5 m/s beside the
    truck (its caution, the paper's figure 4). b0 is data: one compile for both."""
    _, run = paper
    key = jax.random.PRNGKey(seed)
    sure = active_inference.make_params(ENV, **active_inference.OPEN_LOOP, b0=0.0)
    xy, v, _, _ = run(key, sure, *_script())
    beside = (xy[:, 0] > -10.0) & (xy[:, 0] < 10.0)
    assert v[beside, 0].min() > 9.5 and np.abs(xy[:, 1]).max() < 0.3 and xy[69, 0] > ENV.goal_x_m
    unsure = active_inference.make_params(ENV, **active_inference.OPEN_LOOP, b0=0.8)
    xy, v, _, _ = run(key, unsure, *_script())
    assert v[(xy[:, 0] > -10.0) & (xy[:, 0] < 10.0), 0].min() < 8.5
