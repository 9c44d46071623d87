"""Episodes of any agent in the world: ``episode`` keeps every step (one ``lax.scan``), ``outcome``
keeps only the per-episode metrics (a ``while_loop`` that stops when the episode ends).

The world freezes once an episode terminates, so a fixed ``max_steps`` scan is exact; ``alive`` marks
the steps that belong to the episode. The per-episode metrics (``metrics``, ``outcome``) follow the
paper (section 4.1.2); their names are defined in the glossary of ``aifdrive.evaluation.metrics``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from aifdrive.agents.base import Agent, with_world
from aifdrive.world import scenario
from aifdrive.world.params import EnvParams


class Episode(NamedTuple):
    """Per-step arrays (leading axis: step 0..max_steps, step 0 = the initial state)."""

    state: scenario.EnvState
    obs: jax.Array  # (S+1, 10)
    action_mps2: jax.Array  # (S+1, 2) action taken in that state (0 at the final state)
    alive: jax.Array  # (S+1,) the state belongs to the episode (up to and including its last state)
    info: dict  # agent info per step, (S+1, ...) (empty when not kept)


def start(key, env: EnvParams):
    """How every episode with this key begins: (obs0, state0, agent-init key, loop key)."""
    k_reset, k_init, k_loop = jax.random.split(key, 3)
    obs0, s0 = scenario.reset(k_reset, env)
    return obs0, s0, k_init, k_loop


def initial_state(key, env: EnvParams) -> scenario.EnvState:
    """The world state an episode with this key starts from (as ``episode`` and ``outcome`` draw it)."""
    return start(key, env)[1]


def episode(key, agent: Agent, env: EnvParams, *, keep_info: bool = True, max_steps: int | None = None) -> Episode:
    """Run one episode as a scan. Pure: jit it with ``agent`` and ``env`` closed over or as arguments."""
    n = int(max_steps if max_steps is not None else env.max_steps)
    obs0, s0, k_init, k_loop = start(key, env)
    params = with_world(agent.params, env)  # what the driver sees of this world, at its start
    a0 = agent.init(k_init, params)

    def body(carry, k):
        obs, s, a_state, done = carry
        k_act, k_step = jax.random.split(k)
        action, a_state2, info = agent.act(k_act, a_state, obs, params)
        obs2, s2, _, term, trunc, _ = scenario.step(k_step, s, action, env)
        # state s2 belongs to the episode iff it had not ended before this step (the final state does)
        out = (s, obs, action, ~done, info if keep_info else {})
        return (obs2, s2, a_state2, done | term | trunc), out

    (obs_f, s_f, _, _), (states, obss, acts, alive_next, infos) = jax.lax.scan(
        body, (obs0, s0, a0, jnp.array(False)), jax.random.split(k_loop, n)
    )
    cat = lambda xs, x: jnp.concatenate([xs, x[None]], axis=0)
    states = jax.tree.map(cat, states, s_f)
    last_info = jax.tree.map(lambda v: jnp.zeros_like(v[0]), infos)
    return Episode(
        state=states,
        obs=cat(obss, obs_f),
        action_mps2=cat(acts, jnp.zeros(2, acts.dtype)),
        alive=jnp.concatenate([jnp.ones(1, bool), alive_next]),
        info=jax.tree.map(cat, infos, last_info),
    )


def metrics(ep: Episode, env: EnvParams) -> dict:
    """Outcome of one episode: collided, passed (reached the goal line), timed_out, pass_time_s (nan
    unless passed), min_distance_m (footprint; inf without a pedestrian), min_ttc_s (capped), n_steps,
    min_centre_distance_m (inf without a pedestrian), max_y_m, oncoming_lane_s; each a scalar, named as
    in the glossary of ``aifdrive.evaluation.metrics``."""
    s = ep.state
    alive = ep.alive
    collided = jnp.any(s.collided & alive)
    passed = jnp.any(s.reached_goal & alive)
    n_steps = jnp.sum(alive) - 1  # steps taken
    dist = jax.vmap(scenario.ped_distance_m, in_axes=(0, 0, None))(s.ego_xy_m, s.ped, env)
    centre = jax.vmap(scenario.ped_centre_distance_m)(s.ego_xy_m, s.ped)
    ttc = jax.vmap(scenario.ttc_s, in_axes=(0, None))(s, env)
    y = s.ego_xy_m[:, 1]
    # a step counts dt_s when the state it ends in is beyond the line (the initial state ends no step)
    beyond = (y > scenario.lane_line_y_m(env)) & alive & (jnp.arange(y.shape[0]) > 0)
    return {
        "collided": collided,
        "passed": passed,
        "timed_out": ~collided & ~passed,
        "pass_time_s": jnp.where(passed, n_steps * env.dt_s, jnp.nan),
        "min_distance_m": jnp.min(jnp.where(alive, dist, jnp.inf)),
        "min_ttc_s": jnp.min(jnp.where(alive, ttc, env.ttc_cap_s)),
        "n_steps": n_steps,
        "min_centre_distance_m": jnp.min(jnp.where(alive, centre, jnp.inf)),
        "max_y_m": jnp.max(jnp.where(alive, y, -jnp.inf)),
        "oncoming_lane_s": jnp.sum(beyond) * env.dt_s,
    }


def outcome(key, agent: Agent, env: EnvParams, *, max_steps: int | None = None) -> dict:
    """``metrics(episode(key, agent, env), env)`` without storing the episode: a ``while_loop`` that stops
    when the episode ends, keeping running minima. The same numbers for the same key (same keys, same
    order of random draws), and for a single episode it skips the frozen steps after the end, which the
    fixed-length scan must run (vmapped, a while_loop runs until the batch's last episode ends instead).
    """
    n = int(max_steps if max_steps is not None else env.max_steps)
    obs0, s0, k_init, k_loop = start(key, env)
    keys = jax.random.split(k_loop, n)
    params = with_world(agent.params, env)

    line_y_m = scenario.lane_line_y_m(env)

    def running(s):  # this state's terms of the running minima / maximum: (footprint, ttc, centre, y)
        return (scenario.ped_distance_m(s.ego_xy_m, s.ped, env), scenario.ttc_s(s, env),
                scenario.ped_centre_distance_m(s.ego_xy_m, s.ped), s.ego_xy_m[1])  # fmt: skip

    def body(carry):
        obs, s, a_state, _, t, (min_d, min_ttc, min_c, max_y), n_beyond = carry
        k_act, k_step = jax.random.split(keys[t])
        action, a_state, _ = agent.act(k_act, a_state, obs, params)
        obs, s, _, term, trunc, _ = scenario.step(k_step, s, action, env)
        d, ttc, c, y = running(s)
        best = (jnp.minimum(min_d, d), jnp.minimum(min_ttc, ttc), jnp.minimum(min_c, c), jnp.maximum(max_y, y))
        return obs, s, a_state, term | trunc, t + 1, best, n_beyond + (y > line_y_m)

    init = (obs0, s0, agent.init(k_init, params), jnp.array(False), jnp.array(0, jnp.int32),
            running(s0), jnp.array(0, jnp.int32))  # fmt: skip
    _, s, _, _, t, (min_d, min_ttc, min_c, max_y), n_beyond = jax.lax.while_loop(lambda c: ~c[3] & (c[4] < n), body, init)
    return {  # reached_goal already excludes a collision (scenario.step)
        "collided": s.collided,
        "passed": s.reached_goal,
        "timed_out": ~s.collided & ~s.reached_goal,
        "pass_time_s": jnp.where(s.reached_goal, t * env.dt_s, jnp.nan),
        "min_distance_m": min_d,
        "min_ttc_s": min_ttc,
        "n_steps": t,
        "min_centre_distance_m": min_c,
        "max_y_m": max_y,
        "oncoming_lane_s": n_beyond * env.dt_s,
    }
