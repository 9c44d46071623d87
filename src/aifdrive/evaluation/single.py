"""One episode of an agent, step by step in Python (so each step's planning time is measured), and its
record on disk: the world's trace format plus the agent's columns, and a config with the episode's
numbers.

This backs ``aifdrive run`` (whose pictures ``aifdrive.viz.episode`` draws). Batches of episodes for
tables use ``rollout.episode`` (one ``lax.scan``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import numpy as np

from aifdrive import io as aio
from aifdrive.agents import registry
from aifdrive.agents.base import Agent, with_world
from aifdrive.config import UnknownParameter
from aifdrive.evaluation import compiles, rollout, trace
from aifdrive.evaluation.executor import enable_compilation_cache
from aifdrive.world import scenario
from aifdrive.world.params import MODE_NAMES, EnvParams


@dataclass
class EpisodeRecord:
    """``episode``: stacked (S+1, ...), the initial state first, every step alive; its info's last row
    repeats the one before (the final state is not acted on). ``plan_ms``: (S+1,) wall time of each
    act() call (0 in the last state)."""

    episode: rollout.Episode
    plan_ms: np.ndarray
    compile_s: float  # the agent step's tracing and compiling (or loading from the persistent cache)
    explained: bool  # the episode ran the agent's ``explain`` step (for the page)
    xla: dict  # every XLA compilation of the episode (``compiles.since``)


def make_agent(name: str, env: EnvParams, options: Sequence[tuple[str, str, Any]] = (),
               extra: Mapping[str, Any] | None = None) -> Agent:  # fmt: skip
    """The agent ``name`` (``agents.registry``) for ``env``, with the overrides ``options``, triples
    (the option that set it, parameter, value), then ``extra`` (``--set KEY=VALUE``). ValueError naming
    the option when the agent has no such parameter (e.g. ``--b0`` for ppo_lstm), or when an option and
    ``extra`` set one parameter."""
    extra = dict(extra or {})
    given = {param: label for label, param, _ in options}
    for param, label in given.items():
        if param in extra:
            raise ValueError(f"{label} and --set {param} both set {param}; give one of them")
    try:
        return registry.make(name, env, **{param: value for _, param, value in options}, **extra)
    except UnknownParameter as err:
        if err.name in given:
            raise ValueError(f"{given[err.name]} does not apply to agent {name} (no parameter {err.name})") from None
        raise


def run_episode(agent: Agent, env: EnvParams, seed: int, explain: bool = False) -> EpisodeRecord:
    """Run one episode, keys derived from ``seed`` as in ``rollout.episode`` (same outcome as the scan). The
    agent's parameters are arguments of its compiled step, as in a batch, so a second run of any parameters
    loads that step from the persistent cache (``executor.enable_compilation_cache``) instead of compiling.
    With ``explain``, an agent that has an ``explain`` step (the same action, more in info, for the episode
    page) runs that one, and ``plan_ms`` times it."""
    enable_compilation_cache()
    before = compiles.snapshot()
    params = jax.device_put(with_world(agent.params, env))
    obs, s, k_init, k_loop = jax.jit(rollout.start)(jax.random.PRNGKey(seed), env)
    explained = explain and agent.explain is not None
    act = jax.jit(agent.explain if explained else agent.act)
    step = jax.jit(scenario.step)
    a_state = agent.init(k_init, params)
    states, observations, actions, infos, plan_ms = [s], [obs], [], [], []
    t0 = time.perf_counter()
    jax.block_until_ready(act(k_loop, a_state, obs, params))  # compile once, outside the timings
    compile_s = time.perf_counter() - t0
    for k in jax.random.split(k_loop, int(env.max_steps)):
        k_act, k_step = jax.random.split(k)
        t0 = time.perf_counter()
        action, a_state, info = jax.block_until_ready(act(k_act, a_state, obs, params))
        plan_ms.append((time.perf_counter() - t0) * 1e3)
        obs, s, _, term, trunc, _ = step(k_step, s, action, env)
        states.append(s)
        observations.append(obs)
        actions.append(np.asarray(action))
        infos.append(info)
        if bool(term) or bool(trunc):
            break
    stack = lambda xs: jax.tree.map(lambda *v: np.stack([np.asarray(x) for x in v]), *xs)
    episode = rollout.Episode(
        state=stack(states),
        obs=stack(observations),
        action_mps2=np.concatenate([np.stack(actions), np.zeros((1, 2))]),
        alive=np.ones(len(states), bool),
        info=stack(infos + infos[-1:]),
    )
    return EpisodeRecord(episode=episode, plan_ms=np.asarray(plan_ms + [0.0]), compile_s=compile_s, explained=explained,
                         xla=compiles.since(before))


def episode_summary(rec: EpisodeRecord, env: EnvParams) -> dict:
    """``rollout.metrics`` of the episode (pass_time_s None unless it passed) with its outcome label, the
    pedestrian's mode and the planning times, as JSON values."""
    m = {k: np.asarray(v).item() for k, v in rollout.metrics(rec.episode, env).items()}
    s = rec.episode.state
    ped = int(s.ped.mode[0]) if bool(s.ped.exists[0]) else MODE_NAMES.index("none")
    return {
        "outcome": trace.outcome_label(m["collided"], m["passed"]),
        "collided": m["collided"],
        "passed": m["passed"],
        "pass_time_s": m["pass_time_s"] if m["passed"] else None,
        "min_distance_m": m["min_distance_m"],
        "min_ttc_s": m["min_ttc_s"],
        "min_centre_distance_m": m["min_centre_distance_m"],
        "max_y_m": m["max_y_m"],
        "oncoming_lane_s": m["oncoming_lane_s"],
        "mean_plan_ms": float(np.mean(rec.plan_ms[:-1])),
        "compile_s": rec.compile_s,
        "xla_compiles": rec.xla,
        "ped_mode": MODE_NAMES[ped],
        "n_steps": m["n_steps"],
    }


def trace_rows(rec: EpisodeRecord, env: EnvParams) -> list[dict]:
    """World trace rows plus presence_belief (NaN for an agent without a belief), action_lon_mps2,
    action_lat_mps2, plan_ms, the measured detection (det_seen, det_x_m, det_y_m: the observation the agent
    acted on) and every scalar of the agent's info (e.g. efe_<term>, runner_up_efe_<term>), in its order."""
    ep = rec.episode
    rows = trace.state_rows(ep.state, env)
    scalars = {k: np.asarray(v) for k, v in ep.info.items() if np.ndim(v) == 1}
    scalars.pop("presence_belief", None)
    clash = set(scalars) & {*rows[0], "action_lon_mps2", "action_lat_mps2", "plan_ms", "det_seen", "det_x_m", "det_y_m"}
    assert not clash, f"agent info keys clash with trace columns: {sorted(clash)}"
    belief = np.asarray(ep.info.get("presence_belief", np.full(len(rows), np.nan)))
    obs = np.asarray(ep.obs)
    for i, r in enumerate(rows):
        r.update(
            presence_belief=float(belief[i]),
            action_lon_mps2=float(ep.action_mps2[i, 0]),
            action_lat_mps2=float(ep.action_mps2[i, 1]),
            plan_ms=float(rec.plan_ms[i]),
            det_seen=int(obs[i, 6] > 0.5), det_x_m=float(obs[i, 7]), det_y_m=float(obs[i, 8]),
            **{k: float(v[i]) for k, v in scalars.items()},
        )
    return rows


AGENT_ARRAYS = "agent_info.npz"


def write_agent_arrays(rec: EpisodeRecord, out_dir: Path) -> Path:
    """The agent's per-step arrays (every info entry that is not a scalar: particles, plans, candidates),
    stacked (S+1, ...) like the trace's rows, as ``out_dir/agent_info.npz``."""
    arrays = {k: np.asarray(v) for k, v in rec.episode.info.items() if np.ndim(v) > 1}
    return aio.atomic_write(Path(out_dir) / AGENT_ARRAYS, lambda p: np.savez_compressed(p, **arrays), suffix=".npz")


def write_episode(rec: EpisodeRecord, env: EnvParams, out_dir: Path, config: dict) -> dict:
    """trace.csv, agent_info.npz and config.json (``config`` with the world, the summary and the run's
    metadata) into ``out_dir``; returns the summary."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = episode_summary(rec, env)
    trace.write_trace_csv(out_dir / "trace.csv", trace_rows(rec, env))
    write_agent_arrays(rec, out_dir)
    record = {**config, "world": env.to_dict(), "summary": summary, **aio.run_metadata()}
    aio.write_json(out_dir / "config.json", record)
    return summary
