"""The paper's minimum distance (MD): centre to centre, ego to pedestrian, over the runs without a collision,
for the active-inference agent at its defaults on the episodes of ``aifdrive evaluate --seed 0``. The harness's
MD is measured from the ego's footprint (docs/model.md, World: Collision, distance, TTC).

    python benchmarks/centre_distance.py 120                       # all five modes, 120 episodes each
    python benchmarks/centre_distance.py 120 turning_back,sudden_stop
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive.agents import registry
from aifdrive.evaluation import rollout
from aifdrive.evaluation.spec import agent_world, episode_seed
from aifdrive.world.params import MODES, make_params


def centre_md(mode: str, n_episodes: int):
    """(mean, standard error, runs) of the minimum centre-to-centre distance over the runs without a collision."""
    agent, env = registry.make("active_inference", agent_world()), make_params(mode)
    keys = jnp.stack([jax.random.PRNGKey(episode_seed(0, mode, i)) for i in range(n_episodes)])
    ep = jax.jit(lambda ks: jax.lax.map(lambda k: rollout.episode(k, agent, env, keep_info=False), ks))(keys)
    s = ep.state
    dist = jnp.linalg.norm(s.ego_xy_m - jnp.stack([s.ped.x_m, s.ped.y_m], -1), axis=-1)
    md = np.asarray(jnp.where(ep.alive, dist, jnp.inf).min(-1))[~np.asarray(jnp.any(s.collided & ep.alive, -1))]
    return float(md.mean()), float(md.std(ddof=1) / np.sqrt(md.size)), int(md.size)


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 120
    for mode in sys.argv[2].split(",") if len(sys.argv) > 2 else MODES:
        mean, se, runs = centre_md(mode, n)
        print(f"| {mode} | {mean:.2f} ± {se:.2f} | {runs} |", flush=True)
