"""Why the planner chose its plan (``agents.explain``): the runner-up makes another decision when a candidate
does, the sentence names the term that favours the plan most, and ``explain`` acts as ``act`` does."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.agents import active_inference as aif
from aifdrive.agents import explain, planner, preferences
from aifdrive.evaluation import rollout
from aifdrive.world.params import make_params

ZERO = {k: 0.0 for k in preferences.TERMS}


def _result(first_lon, costs):
    """A PlanResult whose candidates start with the longitudinal actions ``first_lon`` and cost ``costs``."""
    m, t = len(costs), 5
    cand = jnp.zeros((m, t, 2)).at[:, :, 0].set(jnp.asarray(first_lon)[:, None])
    return planner.PlanResult(actions_mps2=cand[0], cost=jnp.min(jnp.asarray(costs)), std_mps2=jnp.zeros((t, 2)),
                              weights=jnp.zeros(m), candidates_mps2=cand, costs=jnp.asarray(costs))  # fmt: skip


def _cost_fn(actions):
    g = actions[:, 0, 0]
    return g, {k: g * (i == 0) for i, k in enumerate(preferences.TERMS)}


def test_the_runner_up_is_the_best_candidate_that_decides_otherwise():
    env = make_params("none")
    # the plan brakes (-2); candidates: brake (cost 1), brake (2), hold (5), speed up (3)
    res = _result([-2.0, -2.0, 0.0, 2.0], [1.0, 2.0, 5.0, 3.0])
    alt = explain.alternatives(res, _cost_fn, jnp.zeros(2), jnp.array([5.0, 0.0]), env, n_top=2)
    assert float(alt.runner_up_action_mps2[0]) == 2.0  # speeds up: the cheapest of the other decisions
    assert alt.top_xy_m.shape == (2, 5, 2) and np.allclose(alt.top_cost, [-2.0, -2.0])
    # every candidate brakes: the runner-up is the second best
    res = _result([-2.0, -1.0, -3.0], [2.0, 1.0, 3.0])
    alt = explain.alternatives(res, _cost_fn, jnp.zeros(2), jnp.array([5.0, 0.0]), env, n_top=1)
    assert float(alt.runner_up_action_mps2[0]) == -2.0


def test_the_sentence_names_the_term_that_favours_the_plan_most():
    chosen = {**ZERO, "contingency": -10.0, "progress": 5.0}
    runner = {**ZERO, "contingency": -2.0, "progress": 2.0, "epistemic": 1.0}  # epistemic counts negative
    gaps = explain.term_gaps(chosen, runner)
    assert gaps["contingency"] == 8.0 and gaps["progress"] == -3.0 and gaps["epistemic"] == -1.0
    s = explain.sentence(-3.0, chosen, runner, 0.0, hidden_share=0.9)
    assert s == "brakes: contingency cost of a hidden pedestrian, 100 % of what favours it over the runner-up (holds its speed; +4.0 nats in all)"
    s = explain.sentence(0.0, {**ZERO, "collision": 1.0, "comfort": 1.0}, {**ZERO, "collision": 4.0, "comfort": 2.0}, 2.0, 0.1)
    assert s.startswith("holds its speed: collision risk of a pedestrian in view, 75 % ") and "(speeds up; +4.0 nats" in s
    assert explain.sentence(1.0, ZERO, ZERO, 1.0, 0.0).startswith("speeds up: no term favours it")
    mixed = explain.sentence(-3.0, chosen, runner, 0.0, hidden_share=0.58)
    assert mixed.startswith("brakes: contingency cost of a pedestrian (58 % of the belief hidden), 100 % ")


def test_explain_acts_as_act_does():
    env = make_params("hesitant")
    params = aif.make_params(env, n_particles=8, n_policies=8, n_elites=2)
    key = jax.random.PRNGKey(3)
    state = aif.init(key, params)
    obs = rollout.start(key, env)[0]
    a1, s1, info1 = jax.jit(aif.act)(key, state, obs, params)
    a2, s2, info2 = jax.jit(aif.explain)(key, state, obs, params)
    np.testing.assert_array_equal(np.asarray(a1), np.asarray(a2))  # the same action, bit for bit
    for x, y in zip(jax.tree.leaves(s1), jax.tree.leaves(s2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    for k, v in info1.items():
        np.testing.assert_array_equal(np.asarray(v), np.asarray(info2[k]), err_msg=k)
    assert set(info2) - set(info1) >= {"top_xy", "runner_up_xy", "runner_up_cost", "hidden_share", "particles_crossing"}
    top_g = sum(sign * np.asarray(info2[f"top_efe_{k}"]) for k, sign in preferences.TERMS.items())
    np.testing.assert_allclose(top_g, np.asarray(info2["top_cost"]), rtol=1e-4, atol=1e-3)  # each candidate's terms
    runner_g = sum(sign * float(info2[f"runner_up_efe_{k}"]) for k, sign in preferences.TERMS.items())
    assert runner_g == pytest.approx(float(info2["runner_up_cost"]), rel=1e-4, abs=1e-3)
    assert 0.0 <= float(info2["hidden_share"]) <= 1.0
