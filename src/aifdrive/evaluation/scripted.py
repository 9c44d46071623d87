"""An agent's closed loop against a scripted situation: where a pedestrian is at each step (or that there is
none), and phantom detections at chosen steps, fed to the agent as its observations while the ego moves as the
world moves it (``scenario.ego_step``). No sensor faults but the scripted phantoms; the pedestrian is detected
wherever it is in view.

One compiled function serves every script, seed and numeric parameter of the world and the agent (they are
data); ``tests/test_behaviour.py`` states properties on it, ``benchmarks/one_phantom.py`` measures what one
phantom does.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive.agents.base import Agent
from aifdrive.world import geometry, scenario


class Script(NamedTuple):
    """A situation over T steps."""

    ped_xy_m: jax.Array  # (T, 2) where the pedestrian is at each step
    ped_exists: jax.Array  # (T,) bool
    phantom_xy_m: jax.Array  # (T, 2) where a phantom is reported
    phantom: jax.Array  # (T,) bool: the step's detection is the phantom (whatever is in view)


class Trace(NamedTuple):
    """What the ego did, as NumPy arrays."""

    ego_xy_m: np.ndarray  # (T, 2) after each step
    ego_v_mps: np.ndarray  # (T, 2)
    gap_m: np.ndarray  # (T,) footprint to pedestrian (inf where none)
    collided: np.ndarray  # () bool


def script(n_steps: int, ped_xy_m=None, phantoms: dict | None = None) -> Script:
    """A pedestrian standing at ``ped_xy_m`` all along (None: no pedestrian), and ``phantoms`` {step: (x, y)}."""
    phantoms = phantoms or {}
    ped = jnp.zeros((n_steps, 2)) if ped_xy_m is None else jnp.broadcast_to(jnp.asarray(ped_xy_m, jnp.float32), (n_steps, 2))
    at = np.zeros((n_steps, 2), np.float32)
    for step, xy in phantoms.items():
        at[step] = xy
    flags = np.isin(np.arange(n_steps), list(phantoms))
    return Script(ped, jnp.full(n_steps, ped_xy_m is not None), jnp.asarray(at), jnp.asarray(flags))


def time_to_goal_s(trace: Trace, env) -> np.ndarray:
    """(...) seconds until the ego's centre passes the goal; the loop's length where it never does."""
    arrived = trace.ego_xy_m[..., 0] > env.goal_x_m
    return np.where(arrived.any(-1), arrived.argmax(-1) + 1, arrived.shape[-1]) * env.dt_s


def closed_loop(agent: Agent, n_steps: int):
    """run(key, params, script) -> ``Trace``: one jitted closed loop of ``agent`` over ``n_steps`` steps from the
    world's start (``params.env``: the ego's start position and speed). ``run.batched(keys, params, script)``
    runs it for a batch of keys (vmap), each trace field with a leading batch axis."""

    def loop(key, params, s: Script):
        env = params.env

        def body(carry, t):
            st, xy, v, a, collided = carry
            seen = s.ped_exists[t] & scenario.visible(xy, s.ped_xy_m[t], env)
            det = jnp.where(s.phantom[t], s.phantom_xy_m[t], s.ped_xy_m[t])
            flag = (seen | s.phantom[t])[None].astype(jnp.float32)
            obs = jnp.concatenate([xy, v, a, flag, det, collided[None].astype(jnp.float32)])
            action, st, _ = agent.act(jax.random.fold_in(key, t), st, obs, params)
            xy, v, a = scenario.ego_step(xy, v, action, env)
            gap = geometry.point_box_distance(s.ped_xy_m[t], xy, scenario.ego_size(env))
            gap = jnp.where(s.ped_exists[t], gap, jnp.inf)
            return (st, xy, v, a, collided | (gap < env.collision_dist_m)), (xy, v, gap)

        start = (jnp.array([env.ego_x0_m, env.ego_y0_m]), jnp.array([env.ego_vx0_mps, env.ego_vy0_mps]))
        carry = (agent.init(key, params), *start, jnp.zeros(2), jnp.array(False))
        (*_, collided), (xy, v, gap) = jax.lax.scan(body, carry, jnp.arange(n_steps))
        return xy, v, gap, collided

    one, many = jax.jit(loop), jax.jit(jax.vmap(loop, in_axes=(0, None, None)))

    def run(key, params, s: Script) -> Trace:
        return Trace(*(np.asarray(x) for x in one(key, params, s)))

    run.batched = lambda keys, params, s: Trace(*(np.asarray(x) for x in many(keys, params, s)))
    return run
