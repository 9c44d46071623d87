"""One episode of an agent, step by step in Python (so each step's planning time is measured), written
to disk as the world's trace format plus the agent's columns, a config, a summary PNG and a GIF.

This backs ``aifdrive run``. Batches of episodes for tables use ``rollout.episode`` (one ``lax.scan``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive import io as aio
from aifdrive.agents.base import Agent
from aifdrive.evaluation import rollout, trace
from aifdrive.world import scenario
from aifdrive.world.params import MODE_NAMES, EnvParams


@dataclass
class EpisodeRecord:
    states: scenario.EnvState  # stacked (S+1, ...), the initial state first
    actions_mps2: np.ndarray  # (S+1, 2), the action taken in each state (0 in the last)
    infos: dict  # stacked agent info (S+1, ...) (the last repeats the one before)
    plan_ms: np.ndarray  # (S+1,) wall time of each act() call (0 in the last state)
    compile_s: float


def run_episode(agent: Agent, env: EnvParams, seed: int) -> EpisodeRecord:
    """Run one episode, keys derived from ``seed`` as in ``rollout.episode`` (same outcome as the scan)."""
    obs, s, k_init, k_loop = jax.jit(rollout.start)(jax.random.PRNGKey(seed), env)
    act = jax.jit(agent.act)
    step = jax.jit(scenario.step)
    a_state = agent.init(k_init, agent.params)
    states, actions, infos, plan_ms = [s], [], [], []
    t0 = time.perf_counter()
    jax.block_until_ready(act(k_loop, a_state, obs, agent.params))  # compile once, outside the timings
    compile_s = time.perf_counter() - t0
    for k in jax.random.split(k_loop, int(env.max_steps)):
        k_act, k_step = jax.random.split(k)
        t0 = time.perf_counter()
        action, a_state, info = jax.block_until_ready(act(k_act, a_state, obs, agent.params))
        plan_ms.append((time.perf_counter() - t0) * 1e3)
        obs, s, _, term, trunc, _ = step(k_step, s, action, env)
        states.append(s)
        actions.append(np.asarray(action))
        infos.append(info)
        if bool(term) or bool(trunc):
            break
    stack = lambda xs: jax.tree.map(lambda *v: np.stack([np.asarray(x) for x in v]), *xs)
    return EpisodeRecord(
        states=stack(states),
        actions_mps2=np.concatenate([np.stack(actions), np.zeros((1, 2))]),
        infos=stack(infos + infos[-1:]),
        plan_ms=np.asarray(plan_ms + [0.0]),
        compile_s=compile_s,
    )


def summarize(rec: EpisodeRecord, env: EnvParams) -> dict:
    """Outcome, pass time, minimum distance and TTC, mean planning time of one episode."""
    s = rec.states
    dist = np.asarray(jax.vmap(scenario.ped_distance_m, in_axes=(0, 0, None))(s.ego_xy_m, s.ped, env))
    ttc = np.asarray(jax.vmap(scenario.ttc_s, in_axes=(0, None))(s, env))
    collided, passed = bool(s.collided[-1]), bool(s.reached_goal[-1])
    n_steps = len(rec.plan_ms) - 1
    ped = int(s.ped.mode[0]) if bool(s.ped.exists[0]) else MODE_NAMES.index("none")
    return {
        "outcome": trace.outcome(collided, passed),
        "collided": collided,
        "passed": passed,
        "pass_time_s": n_steps * float(env.dt_s) if passed else None,
        "min_distance_m": float(dist.min()),
        "min_ttc_s": float(ttc.min()),
        "mean_plan_ms": float(np.mean(rec.plan_ms[:-1])),
        "compile_s": rec.compile_s,
        "ped_mode": MODE_NAMES[ped],
        "n_steps": n_steps,
    }


def trace_rows(rec: EpisodeRecord, env: EnvParams) -> list[dict]:
    """World trace rows plus presence_belief, action_lon_mps2, action_lat_mps2, plan_ms."""
    rows = trace.state_rows(rec.states, env)
    belief = np.asarray(rec.infos.get("presence_belief", np.full(len(rows), np.nan)))
    for i, r in enumerate(rows):
        r.update(
            presence_belief=float(belief[i]),
            action_lon_mps2=float(rec.actions_mps2[i, 0]),
            action_lat_mps2=float(rec.actions_mps2[i, 1]),
            plan_ms=float(rec.plan_ms[i]),
        )
    return rows


def frames(rec: EpisodeRecord, env: EnvParams) -> list[np.ndarray]:
    """Animation frames with the particles (coloured by weight, hidden vs visible), plan and B_t gauge."""
    from aifdrive.world import render

    infos = rec.infos
    out = []
    for i in range(len(rec.plan_ms)):
        s = render.index_states(rec.states, i)
        extras = None
        if "particles_xy" in infos:
            pxy = jnp.asarray(infos["particles_xy"][i])
            vis = np.asarray(scenario.visible(jnp.asarray(s.ego_xy_m), pxy, env)) & (np.asarray(infos["particles_z"][i]) > 0)
            extras = render.Extras(
                particles_xy=np.asarray(pxy), particles_w=np.asarray(infos["particles_weight"][i]) * np.asarray(infos["particles_z"][i]),
                particles_visible=vis, plan_xy=np.asarray(infos["planned_xy"][i]),
                belief=float(infos["presence_belief"][i]),
            )  # fmt: skip
        out.append(render.render_frame(s, env, extras=extras))
    return out


def write_episode(rec: EpisodeRecord, env: EnvParams, out_dir: Path, config: dict, *, gif: bool = True) -> dict:
    """trace.csv, config.json, episode.png (and episode.gif) into ``out_dir``; returns the summary."""
    from aifdrive.viz import plots
    from aifdrive.world import render

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = trace_rows(rec, env)
    summary = summarize(rec, env)
    trace.write_trace_csv(out_dir / "trace.csv", rows)
    trace.write_config_json(out_dir / "config.json", {**config, "summary": summary, **aio.run_metadata()})
    cols = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    plots.episode_figure(cols, env, out_dir / "episode.png", title=f"{config.get('agent', '')}: {summary['outcome']}")
    if gif:
        render.write_animation(out_dir / "episode.gif", frames(rec, env))
    return summary
