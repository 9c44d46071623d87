"""Collision rate of the cruise driver (holds 10 m/s, action 0) per pedestrian mode: how hard the world is
for a driver that ignores the pedestrian. 1,000 episodes per mode (seeds 0..999), one vmapped lax.scan.

    python benchmarks/world_cruise.py [--episodes 1000]

Prints a Markdown table (the one in docs/experiments.md, "How dangerous is the world?").
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive.evaluation.simulate import cruise_rollout_batch
from aifdrive.world.params import MODE_NAMES, make_params


def measure(mode: str, n_episodes: int) -> dict:
    p = make_params(mode)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(n_episodes))  # episode i = seed i of `aifdrive simulate`
    s = jax.tree.map(np.asarray, cruise_rollout_batch(keys, p, int(p.max_steps)))
    collided = s.collided[:, -1]
    end = np.argmax(s.collided | s.reached_goal, axis=1)
    first_seen = np.where(s.ped_visible.any(1), np.argmax(s.ped_visible, 1) * p.dt_s, np.nan)
    cr = collided.mean()
    return {
        "mode": mode,
        "cr": cr,
        "se": np.sqrt(cr * (1 - cr) / n_episodes),
        "t_collision_s": np.mean(end[collided] * p.dt_s) if collided.any() else np.nan,
        "t_first_seen_s": np.nanmean(first_seen) if np.isfinite(first_seen).any() else np.nan,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = [measure(m, args.episodes) for m in MODE_NAMES]
    wall = time.perf_counter() - t0
    f = lambda v, d=2: "—" if not np.isfinite(v) else f"{v:.{d}f}"
    print("| mode | collision rate (± s.e.) | mean collision time [s] | mean first sighting [s] |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['mode']} | {f(r['cr'], 3)} ± {f(r['se'], 3)} | {f(r['t_collision_s'])} | {f(r['t_first_seen_s'])} |")
    print(f"\n{args.episodes} episodes per mode, seeds 0..{args.episodes - 1}; {wall:.1f} s wall on {jax.devices()[0].platform}")


if __name__ == "__main__":
    main()
