"""Our agent (paper defaults) in a variant of the world: which of the world's choices cost pass time.
The same episode seeds as ``aifdrive evaluate --seed 0``; world parameters after the episode count,
agent parameters after ``--``. One core, one episode after another (as the harness runs them).
``aifdrive evaluate -p NAME=VALUE --set KEY=VALUE`` runs the same variant with the harness's files and resume.

    python benchmarks/world_variants.py 20                                         # the world as shipped
    python benchmarks/world_variants.py 20 ped_walk_speed_lo_mps=4 ped_walk_speed_hi_mps=8
    python benchmarks/world_variants.py 20 ss_stop_hi_m=1.75 -- hazard_per_s=0.2
"""

from __future__ import annotations

import sys

from aifdrive.evaluation.bench import pin_to_one_core

pin_to_one_core()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from aifdrive.agents import active_inference  # noqa: E402
from aifdrive.evaluation import metrics, rollout  # noqa: E402
from aifdrive.evaluation.spec import episode_seed, parse_set  # noqa: E402
from aifdrive.world.params import MODES, make_params  # noqa: E402


def main(argv: list[str]) -> None:
    n_episodes, rest = int(argv[0]), argv[1:]
    cut = rest.index("--") if "--" in rest else len(rest)
    world, agent_kw = parse_set(rest[:cut]), parse_set(rest[cut + 1 :])
    agent = active_inference.make(make_params("random", **world), **agent_kw)  # the agent's model: mode unknown
    rows = []
    for mode in MODES:
        env = make_params(mode, **world)
        keys = jnp.stack([jax.random.PRNGKey(episode_seed(0, mode, i)) for i in range(n_episodes)])
        run = jax.jit(lambda ks: jax.lax.map(lambda k: rollout.outcome(k, agent, env), ks))  # noqa: B023 (used at once)
        out = jax.tree.map(np.asarray, run(keys))
        rows += [{"mode": mode, **{k: v[i] for k, v in out.items()}} for i in range(n_episodes)]
    by_mode = metrics.summarize_by_mode(rows, MODES, MODES)
    print("| mode | CR | PT [s] | timeouts |\n|---|---|---|---|")
    for name in (*MODES, metrics.POOLED):
        s = by_mode[name]
        pt = f"{s['pass_time_s']['mean']:.2f}" if s["pass_time_s"] else "-"
        print(f"| {name} | {s['collision_rate']['mean']:.3f} | {pt} | {s['n_timed_out']} |")


if __name__ == "__main__":
    main(sys.argv[1:] or ["20"])
