"""Why the planner chose its plan: the runner-up, and the named EFE terms that separate the two.

The executed plan is the MPPI average of the last sample set (``planner.plan``). Its runner-up is the best
candidate of that set whose first action makes another decision (``decision``: brakes, holds its speed, speeds
up); where every candidate makes the same one, the second best. ``alternatives`` (pure, jit-able) picks it and
the best few candidates to draw; ``sentence`` says which term decided, from the two plans' terms.
"""

from __future__ import annotations

from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp

from aifdrive.agents import planner, preferences
from aifdrive.world.params import EnvParams

DECISIONS = ("brakes", "holds its speed", "speeds up")
# a first longitudinal action below -0.5 m/s^2 brakes, above +0.5 speeds up: below the comfort term's notice
# (0.5 (0.5 / 3)^2 = 0.014 nats a step at its 3 m/s^2 std), so "holds its speed" is what a passenger would not feel
DECISION_MPS2 = 0.5
TERM_WORDS = {"progress": "progress", "lane": "keeping its lane", "edges": "the road edge", "comfort": "comfort",
              "collision": "collision risk", "contingency": "contingency cost", "epistemic": "information gain"}  # fmt: skip
PEDESTRIAN_TERMS = ("collision", "contingency", "epistemic")


def decision(lon_mps2):
    """Index into ``DECISIONS`` of a first longitudinal action (...,) [m/s^2]."""
    return jnp.where(lon_mps2 < -DECISION_MPS2, 0, jnp.where(lon_mps2 > DECISION_MPS2, 2, 1))


class Alternatives(NamedTuple):
    top_xy_m: jax.Array  # (min(n_top, M), T, 2) the best candidates of the last sample set, best first
    top_cost: jax.Array  # (n_top,) their G
    top_terms: dict  # name -> (n_top,) their discounted terms
    runner_up_xy_m: jax.Array  # (T, 2)
    runner_up_action_mps2: jax.Array  # (2,) its first action
    runner_up_cost: jax.Array  # () its G
    runner_up_terms: dict  # name -> () its discounted terms (``preferences.TERMS``)


def alternatives(res: planner.PlanResult, cost_fn, ego_xy_m, ego_v_mps, env: EnvParams, n_top: int) -> Alternatives:
    """The runner-up of the plan ``res`` and the ``n_top`` best candidates of its last sample set, rescored
    by ``cost_fn`` (``planner.plan_costs``: actions (m, T, 2) -> (G, terms)). ego (2,) now."""
    cand, cost = res.candidates_mps2, res.costs
    n = min(n_top, cand.shape[0])  # M may be below n_top (M >= 2)
    other = decision(cand[:, 0, 0]) != decision(res.actions_mps2[0, 0])
    order = jnp.argsort(cost)
    runner = jnp.where(jnp.any(other), jnp.argmin(jnp.where(other, cost, jnp.inf)), order[1])
    pick = jnp.concatenate([order[:n], runner[None]])
    g, terms = cost_fn(cand[pick])
    xy, _, _ = planner.rollout_ego(ego_xy_m, ego_v_mps, cand[pick], env)
    return Alternatives(xy[:n], g[:n], {k: v[:n] for k, v in terms.items()}, xy[n], cand[runner, 0], g[n],
                        {k: v[n] for k, v in terms.items()})  # fmt: skip


def term_gaps(chosen: Mapping[str, float], runner_up: Mapping[str, float]) -> dict:
    """What each named term adds to G of the runner-up over G of the chosen plan (nats; sign as in ``preferences.TERMS``):
    > 0 favours the chosen plan. Their sum is G(runner-up) - G(chosen)."""
    return {k: sign * (float(runner_up[k]) - float(chosen[k])) for k, sign in preferences.TERMS.items()}


def sentence(lon_mps2: float, chosen: Mapping[str, float], runner_up: Mapping[str, float], runner_up_lon_mps2: float,
             hidden_share: float) -> str:  # fmt: skip
    """One line on the decision: what the car does, the term that favours it most over the runner-up, and that
    term's share of all that favours it, e.g. "brakes: contingency cost of a hidden pedestrian, 62 % of what
    favours it over the runner-up (holds its speed; +3.1 nats in all)". A pedestrian term says where the belief
    holds the pedestrian: ``hidden_share``, the z=1 weight in the truck's shadow, is >= 0.9 (hidden), <= 0.1
    (in view), or given (the terms are not split by particle, so a mixed belief is named as mixed)."""
    act, other = DECISIONS[int(decision(lon_mps2))], DECISIONS[int(decision(runner_up_lon_mps2))]
    gaps = term_gaps(chosen, runner_up)
    total = sum(gaps.values())
    pro = {k: v for k, v in gaps.items() if v > 0}
    if not pro:
        return f"{act}: no term favours it over the runner-up ({other}; {total:+.1f} nats in all)"
    k = max(pro, key=pro.get)
    who = ""
    if k in PEDESTRIAN_TERMS:
        who = (" of a hidden pedestrian" if hidden_share >= 0.9 else " of a pedestrian in view" if hidden_share <= 0.1
               else f" of a pedestrian ({hidden_share:.0%} of the belief hidden)")  # fmt: skip
    return (f"{act}: {TERM_WORDS[k]}{who}, {pro[k] / sum(pro.values()):.0%} of what favours it over the runner-up "
            f"({other}; {total:+.1f} nats in all)").replace("%", " %")  # fmt: skip
