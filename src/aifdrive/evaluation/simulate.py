"""Open-loop episodes of the world (a fixed action sequence, no agent), and ``simulate``: one cruise
episode written to disk as trace.csv, config.json and episode.gif.

Keys are split exactly as the Gymnasium wrapper splits them (``PRNGKey(seed)``, one split for reset, one
per step), so ``simulate(mode, seed)`` replays ``gymnasium.make(..., mode=mode)`` reset with ``seed``
and stepped with action 0; so do ``cruise_rollout`` / ``cruise_rollout_batch`` for a key ``PRNGKey(seed)``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive import io as aio
from aifdrive.evaluation import rollout, trace
from aifdrive.world import scenario
from aifdrive.world.params import MODE_NAMES, EnvParams, make_params


def open_loop_rollout(key, params: EnvParams, actions_mps2):
    """Reset, then apply ``actions_mps2`` (T, 2) [m/s^2]. Returns the stacked ``EnvState`` (T + 1, ...),
    the initial state first. Steps after termination repeat the terminal state (``scenario.step``)."""
    key, k_reset = jax.random.split(key)
    _, s0 = scenario.reset(k_reset, params)

    def body(carry, action):
        key, s = carry
        key, k = jax.random.split(key)
        _, s, *_ = scenario.step(k, s, action, params)
        return (key, s), s

    _, states = jax.lax.scan(body, (key, s0), actions_mps2)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), s0, states)


@partial(jax.jit, static_argnames="n_steps")
def cruise_rollout(key, params: EnvParams, n_steps: int):
    """One cruise episode (action 0: hold the start speed). Stacked ``EnvState`` (n_steps + 1, ...)."""
    return open_loop_rollout(key, params, jnp.zeros((n_steps, 2), jnp.float32))


@partial(jax.jit, static_argnames="n_steps")
def cruise_rollout_batch(keys, params: EnvParams, n_steps: int):
    """``cruise_rollout`` vmapped over keys (B, 2). Stacked ``EnvState`` (B, n_steps + 1, ...)."""
    return jax.vmap(lambda k: open_loop_rollout(k, params, jnp.zeros((n_steps, 2), jnp.float32)))(keys)


# jitted exactly as the Gymnasium wrapper jits them, so both share one compilation
_reset = jax.jit(scenario.reset)
_step = jax.jit(scenario.step)


def cruise_episode(seed: int, params: EnvParams):
    """One cruise episode stepped as the Gymnasium wrapper steps it (``reset(seed=seed)``, then action 0),
    stopping at its end. Stacked ``EnvState`` (n_rows, ...) as NumPy, the initial state first."""
    key = jax.random.PRNGKey(seed)
    key, k = jax.random.split(key)
    _, s = _reset(k, params)
    states = [s]
    action = jnp.zeros(2, jnp.float32)
    for _ in range(int(params.max_steps)):
        key, k = jax.random.split(key)
        _, s, _, term, trunc, _ = _step(k, s, action, params)
        states.append(s)
        if bool(term) or bool(trunc):
            break
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *states)


@dataclass(frozen=True)
class SimulationResult:
    out_dir: Path
    mode: str  # as asked (may be "random")
    ped_mode: str  # the pedestrian drawn ("none" when there is none)
    seed: int
    outcome: str  # trace.outcome_label: collided / passed / timed out
    t_end_s: float
    min_distance_m: float
    n_rows: int

    def summary(self) -> str:
        mode = self.mode if self.mode == self.ped_mode else f"{self.mode} ({self.ped_mode})"
        return (f"{mode} seed {self.seed}: {self.outcome} at t = {self.t_end_s:.1f} s "
                f"(min distance {self.min_distance_m:.2f} m) -> {self.out_dir}")  # fmt: skip


def validate_seed(seed: int) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**32:
        raise ValueError(f"seed must be an integer in [0, 2**32); got {seed!r}")
    return int(seed)


def check_inputs(mode: str, seed: int, out_dir: str | os.PathLike, overrides: dict | None = None) -> tuple[EnvParams, int]:
    """(params, seed) for ``simulate``, or a ValueError naming the bad input and what is allowed."""
    seed = validate_seed(seed)
    params = make_params(mode, **(overrides or {}))
    aio.check_out_dir(out_dir)
    return params, seed


def simulate(mode: str, seed: int, out_dir: str | os.PathLike, *, overrides: dict | None = None,
             gif: bool = True) -> SimulationResult:  # fmt: skip
    """Run one cruise episode (action 0) and write ``out_dir/{trace.csv, config.json, episode.gif}``.

    Every input is validated (``ValueError`` naming the parameter) before anything runs.
    """
    params, seed = check_inputs(mode, seed, out_dir, overrides)
    out = Path(out_dir)
    states = cruise_episode(seed, params)
    n = trace.episode_length(states, params.max_steps)
    rows = trace.state_rows(states, params, n)
    out.mkdir(parents=True, exist_ok=True)
    trace.write_trace_csv(out / "trace.csv", rows, trace.TRACE_COLUMNS)
    config = {
        "kind": "simulate", "driver": "cruise (action 0)", "mode": MODE_NAMES[params.mode], "seed": seed,
        "overrides": dict(overrides or {}), "params": params.to_dict(), **aio.run_metadata(),
    }  # fmt: skip
    aio.write_json(out / "config.json", config)
    if gif:
        from aifdrive.world import render

        frames = render.render_frames(states, params, n)
        render.write_animation(out / "episode.gif", frames, fps=1.0 / params.dt_s)
    alive = np.arange(len(np.asarray(states.step))) < n
    m = rollout.metrics(rollout.Episode(state=states, obs=None, action_mps2=None, alive=alive, info={}), params)
    last = rows[-1]
    return SimulationResult(
        out_dir=out, mode=MODE_NAMES[params.mode], seed=seed,
        ped_mode=MODE_NAMES[int(last["ped_mode"])] if last["ped_exists"] else "none",
        outcome=trace.outcome_label(bool(m["collided"]), bool(m["passed"])), t_end_s=float(last["t_s"]),
        min_distance_m=float(m["min_distance_m"]), n_rows=n,
    )  # fmt: skip
