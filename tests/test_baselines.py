"""Reactive and rule-based baselines: their defining behaviour."""

import jax
import numpy as np
import pytest

from aifdrive.agents import reactive, registry
from aifdrive.evaluation import rollout
from aifdrive.world.params import make_params

SMALL = dict(n_policies=32, n_elites=4)


@jax.jit
def _reactive_episode(key, params, env):
    """An episode of the reactive planner (both baselines are it, with other parameters). The agent's
    and the world's parameters are arguments: one compile for every mode and both baselines."""
    agent = registry.make("reactive", make_params("none"))._replace(params=params)
    return rollout.episode(key, agent, env, max_steps=make_params("none").max_steps)


def _episode(name, mode, seed=0, **kw):
    env = make_params(mode)
    agent = registry.make(name, env, **SMALL, **kw)
    assert agent.act is reactive.act and env.max_steps == make_params("none").max_steps
    return jax.tree.map(np.asarray, _reactive_episode(jax.random.PRNGKey(seed), agent.params, env)), env


@pytest.fixture(scope="module")
def reactive_pair():
    return _episode("reactive", "sudden_appearance"), _episode("reactive", "none")


def test_reactive_ignores_a_hidden_pedestrian(reactive_pair):
    (with_ped, _), (empty, _) = reactive_pair
    seen = with_ped.state.ped_visible
    first = int(np.argmax(seen)) if seen.any() else len(seen)
    assert first > 5
    # until it sees the pedestrian, it drives exactly as on the empty road
    np.testing.assert_array_equal(with_ped.action_mps2[:first], empty.action_mps2[:first])
    # and once it sees it, it acts differently
    assert not np.allclose(with_ped.action_mps2[first : first + 10], empty.action_mps2[first : first + 10])


def test_reactive_does_not_slow_for_the_truck(reactive_pair):
    _, (empty, _) = reactive_pair
    v = empty.state.ego_v_mps[empty.alive, 0]
    assert v.min() > 9.0


@pytest.fixture(scope="module")
def rule_based_empty():
    return _episode("rule_based", "none")


def test_rule_based_holds_its_speed_cap_in_the_zone(rule_based_empty):
    ep, env = rule_based_empty
    agent = registry.make("rule_based", env)
    t = agent.params.track
    x, v = ep.state.ego_xy_m[ep.alive, 0], ep.state.ego_v_mps[ep.alive, 0]
    in_zone = (x >= t.zone_start_x_m) & (x <= t.zone_end_x_m)
    assert in_zone.sum() > 10
    assert v[in_zone].max() <= t.zone_speed_mps + 1e-3
    assert v[in_zone].mean() > t.zone_speed_mps - 1.0, "it should hold the zone speed, not crawl"
    assert v[x > t.zone_end_x_m + 10].max() > t.zone_speed_mps + 2.0, "it should speed up after the zone"


def test_baselines_are_selectable_by_name_and_refuse_bad_parameters():
    env = make_params("none")
    for name in ("reactive", "rule_based"):
        assert registry.make(name, env).name == name
    with pytest.raises(ValueError, match="zone_speed_mps"):
        registry.make("rule_based", env, zone_speed_mps=-1.0)
    with pytest.raises(ValueError, match="agent must be one of"):
        registry.make("cautious", env)
