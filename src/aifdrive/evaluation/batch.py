"""One batch of episodes, in a worker: what executor workers import (``run_batch``), kept free of run
and sweep bookkeeping so that a worker process loads only this, the spec and the store.

A batch is one jitted ``lax.map`` of ``rollout.outcome`` (an episode as a ``while_loop`` that stops when
it ends) over a fixed batch size: a short last batch is padded, so each worker compiles once per
configuration. The world parameters are an argument, not a constant, so one compiled function serves
every mode. Compiled functions and built agents are cached per worker process.
"""

from __future__ import annotations

import time
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from aifdrive.evaluation import store
from aifdrive.evaluation.spec import AgentSpec, EvalConfig, episode_seed
from aifdrive.world.params import MODE_NAMES, NONE, make_params

DEFAULT_BATCH = 8


class BatchTask(NamedTuple):
    agent: AgentSpec
    mode: str
    episodes: tuple[int, ...]
    seeds: tuple[int, ...]
    batch_size: int  # padded to this
    world: tuple[tuple[str, Any], ...] = ()  # world overrides (EvalConfig.world): the episodes' and the agent's


_AGENTS: dict = {}  # per worker process: (AgentSpec, world overrides) -> agent
_COMPILED: dict = {}  # per worker process: agent + world overrides + parameter structure + batch size -> executable


def _batch_outcomes(init, act, name, max_steps, keys, params, env):
    """``rollout.outcome`` of each key (B,), plus the pedestrian's drawn mode: {metric: (B,) array}."""
    import jax
    import jax.numpy as jnp

    from aifdrive.agents.base import Agent
    from aifdrive.evaluation import rollout

    agent = Agent(name, params, init, act)

    def one(key):
        out = rollout.outcome(key, agent, env, max_steps=max_steps)
        ped = rollout.initial_state(key, env).ped
        out["ped_mode"] = jnp.where(ped.exists, ped.mode, NONE)
        return out

    # one episode after another (lax.map), not a vmap: each stops when it ends, and on the CPU a vmapped
    # planner step costs more per episode than a single one
    return jax.lax.map(one, keys)


def _keys(seeds: Sequence[int]):
    """PRNG keys (B, 2) of integer seeds: ``PRNGKey(seed)`` each, as a single episode draws it."""
    import jax

    return jax.vmap(jax.random.PRNGKey)(np.asarray(seeds, dtype=np.int32))


def _signature(tree) -> tuple:
    """Structure, shapes and dtypes of a pytree: what a compiled function is specialised on."""
    import jax

    leaves, treedef = jax.tree.flatten(tree)
    return treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x).__name__))) for x in leaves)


def _compiled(spec: AgentSpec, world: tuple, batch_size: int, env) -> tuple[Any, Any, float]:
    """(agent, compiled batch function (keys, env) -> outcomes, compile seconds: 0 when already compiled
    in this process). The agent's parameters (its model of the world with the overrides ``world``
    included) are compile-time constants (folding them makes a planning step cheaper, against one
    compile per configuration and worker); the world's are an argument, so one executable serves
    every mode."""
    import jax

    agent = _AGENTS.get((spec, world)) or _AGENTS.setdefault((spec, world), spec.build(world))
    key = (spec, world, _signature(env), int(env.max_steps), batch_size)
    if key in _COMPILED:
        return agent, _COMPILED[key], 0.0
    fn = jax.jit(lambda keys, world: _batch_outcomes(agent.init, agent.act, agent.name, int(env.max_steps),
                                                     keys, agent.params, world))  # fmt: skip
    t0 = time.perf_counter()
    _COMPILED[key] = fn.lower(_keys([0] * batch_size), env).compile()
    return agent, _COMPILED[key], time.perf_counter() - t0


def run_batch(task: BatchTask) -> dict:
    """Outcomes of a batch: {"outcomes": {metric: (n,) array}, "wall_s", "compile_s", "mean_plan_ms"}.
    ``mean_plan_ms`` = wall time of the batch / the steps its episodes ran (padding included): one agent
    step of one episode (world step and metrics included)."""
    import jax

    env = make_params(task.mode, **dict(task.world))
    agent, compiled, compile_s = _compiled(task.agent, task.world, task.batch_size, env)
    n = len(task.seeds)
    seeds = list(task.seeds) + [task.seeds[-1]] * (task.batch_size - n)  # padding: discarded below
    keys = _keys(seeds)
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(keys, env))
    wall_s = time.perf_counter() - t0
    return {
        "outcomes": {k: np.asarray(v)[:n] for k, v in out.items()},
        "wall_s": wall_s,
        "compile_s": compile_s,
        "mean_plan_ms": wall_s * 1e3 / max(int(np.sum(out["n_steps"])), 1),
    }


def batch_rows(task: BatchTask, result: Mapping, label: str) -> list[dict]:
    """episodes.csv rows of a finished batch, in their on-disk form."""
    o = result["outcomes"]
    rows = []
    for j, (ep, seed) in enumerate(zip(task.episodes, task.seeds)):
        rows.append({
            "agent": label, "mode": task.mode, "episode": ep, "seed": seed,
            "collided": bool(o["collided"][j]), "passed": bool(o["passed"][j]), "timed_out": bool(o["timed_out"][j]),
            "pass_time_s": o["pass_time_s"][j], "min_distance_m": o["min_distance_m"][j],
            "min_ttc_s": o["min_ttc_s"][j], "n_steps": int(o["n_steps"][j]), "ped_mode": MODE_NAMES[int(o["ped_mode"][j])],
            **{k: o[k][j] for k in store.LANE_AND_CENTRE_COLUMNS},
            "mean_plan_ms": round(float(result["mean_plan_ms"]), 4), "batch_size": task.batch_size,
        })  # fmt: skip
    return store.canonical(rows)


def plan_batches(cfg: EvalConfig, done: set, batch_size: int) -> list[BatchTask]:
    """The episodes not yet done, mode by mode, in batches of at most ``batch_size``."""
    tasks = []
    for mode in cfg.modes:
        todo = [i for i in range(cfg.episodes_per_mode) if (mode, i) not in done]
        for s in range(0, len(todo), batch_size):
            eps = tuple(todo[s : s + batch_size])
            seeds = tuple(episode_seed(cfg.seed, mode, i) for i in eps)
            tasks.append(BatchTask(cfg.agent, mode, eps, seeds, batch_size, cfg.world))
    return tasks
