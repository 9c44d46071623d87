"""One batch of episodes, in a worker: what executor workers import (``run_batch``), kept free of run
and sweep bookkeeping so that a worker process loads only this, the spec and the store.

A batch is one jitted ``lax.map`` of ``rollout.outcome`` (an episode as a ``while_loop`` that stops when
it ends) over a fixed batch size: a short last batch is padded. Everything numeric is an argument, not a
constant: the episodes' keys, the agent's parameters, and one world per episode (``world.worlds``; the agent
sees each world's geometry at its start, ``agents.base.with_world``). So a worker compiles once per agent kind
and set of static shapes (M, N, K, T, max_steps, batch size, the static flags), and every mode, sweep point,
robustness level and world variant reuses that executable. Compiled functions and built agents are cached per
worker process, and JAX's persistent cache (``executor``) serves a later process.
"""

from __future__ import annotations

import time
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from aifdrive.evaluation import compiles, store
from aifdrive.evaluation.spec import AgentSpec, EvalConfig
from aifdrive.world import suite as suite_lib
from aifdrive.world import worlds as worlds_lib
from aifdrive.world.params import MODE_NAMES, NONE, make_params

DEFAULT_BATCH = 8


class BatchTask(NamedTuple):
    agent: AgentSpec
    mode: str
    episodes: tuple[int, ...]
    seeds: tuple[int, ...]
    batch_size: int  # padded to this
    world: tuple[tuple[str, Any], ...] = ()  # world overrides (EvalConfig.world) of every episode's world
    suite: str | None = None  # with a family of world.suite, each episode draws its world from it
    split: str = "train"


_AGENTS: dict = {}  # per worker process: AgentSpec -> agent (its model of a world comes with each episode)
_COMPILED: dict = {}  # per worker process: agent kind + signatures of its parameters and the worlds -> executable


def _batch_outcomes(agent, max_steps, keys, params, worlds):
    """``rollout.outcome`` of each (key, world) pair (B,), plus the pedestrian's drawn mode: {metric: (B,)}."""
    import jax
    import jax.numpy as jnp

    from aifdrive.evaluation import rollout

    agent = agent._replace(params=params)

    def one(key_env):
        key, env = key_env
        out = rollout.outcome(key, agent, env, max_steps=max_steps)
        ped = rollout.initial_state(key, env).ped
        out["ped_mode"] = jnp.where(ped.exists, ped.mode, NONE)
        return out

    # one episode after another (lax.map), not a vmap: each stops when it ends, and on the CPU a vmapped
    # planner step costs more per episode than a single one
    return jax.lax.map(one, (keys, worlds))


def _keys(seeds: Sequence[int]):
    """PRNG keys (B, 2) of integer seeds: ``PRNGKey(seed)`` each, as a single episode draws it."""
    import jax

    return jax.vmap(jax.random.PRNGKey)(np.asarray(seeds, dtype=np.int32))


def _signature(tree) -> tuple:
    """Structure (static fields included), shapes and dtypes of a pytree: what a compiled function is
    specialised on."""
    import jax

    leaves, treedef = jax.tree.flatten(tree)
    return treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x).__name__))) for x in leaves)


def compiled(agent, worlds, max_steps: int) -> tuple[Any, float]:
    """(the batch function (keys (B, 2), agent params, worlds) -> outcomes, compiled for this agent kind and
    these signatures; the seconds its tracing and compiling took here: 0 when this process had it already)."""
    import jax

    batch_size = worlds_lib.size(worlds)
    # the agent's code, not its name: the reactive and rule-based drivers share one program
    key = (agent.init, agent.act, _signature(agent.params), _signature(worlds), max_steps, batch_size)
    if key in _COMPILED:
        return _COMPILED[key], 0.0
    fn = jax.jit(lambda keys, params, worlds: _batch_outcomes(agent, max_steps, keys, params, worlds))
    t0 = time.perf_counter()
    _COMPILED[key] = fn.lower(_keys([0] * batch_size), agent.params, worlds).compile()
    return _COMPILED[key], time.perf_counter() - t0


def outcomes(agent, seeds: Sequence[int], worlds, max_steps: int) -> dict:
    """Outcomes of the episodes ``seeds`` (B,), episode i in world i of ``worlds`` (a batch of B,
    ``world.worlds``), each cut at ``max_steps``: {"outcomes": {metric: (B,) array}, "wall_s", "compile_s",
    "xla": {"n", "s", "cache_hits"}}. ``compile_s``: this call's tracing and compiling of the batch function;
    ``xla``: every XLA compilation this call made (``compiles``)."""
    import jax

    if len(seeds) != worlds_lib.size(worlds):
        raise ValueError(f"one world per episode: {len(seeds)} seeds, {worlds_lib.size(worlds)} worlds")
    before = compiles.snapshot()
    keys = _keys(seeds)
    fn, compile_s = compiled(agent, worlds, max_steps)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(keys, agent.params, worlds))
    return {"outcomes": {k: np.asarray(v) for k, v in out.items()}, "wall_s": time.perf_counter() - t0,
            "compile_s": compile_s, "xla": compiles.since(before)}  # fmt: skip


def run_batch(task: BatchTask) -> dict:
    """Outcomes of a batch: ``outcomes``' record, its arrays cut to the task's episodes, and ``mean_plan_ms``
    = wall time of the batch / the steps its episodes ran (padding included): one agent step of one episode
    (world step and metrics included)."""
    env = make_params(task.mode, **dict(task.world))
    spec = task.agent
    agent = _AGENTS.get(spec) or _AGENTS.setdefault(spec, spec.build())
    n = len(task.seeds)
    seeds = list(task.seeds) + [task.seeds[-1]] * (task.batch_size - n)  # padding: discarded below
    if task.suite is None:
        worlds = worlds_lib.repeat(env, task.batch_size)
    else:
        worlds = worlds_lib.stack([suite_lib.episode_world(task.suite, task.split, s, task.mode, dict(task.world))
                                   for s in seeds])  # fmt: skip
    res = outcomes(agent, seeds, worlds, int(env.max_steps))
    steps = int(np.sum(res["outcomes"]["n_steps"]))
    res["outcomes"] = {k: v[:n] for k, v in res["outcomes"].items()}
    res["mean_plan_ms"] = res["wall_s"] * 1e3 / max(steps, 1)
    return res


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
        todo = [i for i in range(cfg.n_episodes(mode)) if (mode, i) not in done]
        for s in range(0, len(todo), batch_size):
            eps = tuple(todo[s : s + batch_size])
            seeds = tuple(cfg.episode_seed(mode, i) for i in eps)
            tasks.append(BatchTask(cfg.agent, mode, eps, seeds, batch_size, cfg.world, cfg.suite, cfg.split))
    return tasks
