"""How fast could a driver pass that knew the pedestrian's future? A clairvoyant bound on pass time.

For each of the first N episodes of every mode of ``aifdrive evaluate --seed S`` (the same initial states
and world keys, so the same pedestrian for the same ego motion), a cross-entropy search drives the world
itself (``scenario.step``, vmapped over candidates): a candidate is a sequence of (longitudinal, lateral)
accelerations, linear between knots every ``KNOT_STEPS`` steps, and scores its steps to the goal if its
footprint never comes closer to the pedestrian than ``--margin`` metres (the world's collision distance
is 1 m), else a penalty. The world reacts to the ego as it does to any agent (activation and trigger
distances), so the search sees exactly what its motion causes. The best pass found is an upper bound on
the clairvoyant optimum for that episode (the search may miss a faster one), so the mean over episodes
says how much of a driver's pass time the world itself demands. It knows what no agent knows; it is a
measure of the world, not a baseline.

The ego's speed is capped at ``--speed-max`` (10 m/s, the desired speed of our agent and the baselines and
the paper's start speed): without the cap the search wins by outrunning the pedestrian, whose activation
depends on the ego's distance only (with the world's 25 m/s and a 2.5 m margin: 4.4 s pooled). World overrides
``key=value`` go after N.

    python benchmarks/clairvoyant.py 120                # 120 episodes per mode, margin 1 m (no collision); ~4 min
    python benchmarks/clairvoyant.py 120 --margin 2.5   # keeping 2.5 m from the footprint
    python benchmarks/clairvoyant.py 120 --compare results/reproduction/ablation/rho_h=0.3_b0=0.8/episodes.csv
    python benchmarks/clairvoyant.py 20 --suite varied --split test   # the family's bound, the same episodes as
                                                                      # aifdrive evaluate --suite varied --split test
"""

from __future__ import annotations

import argparse
import csv

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive.agents import planner
from aifdrive.evaluation import rollout
from aifdrive.evaluation.spec import episode_seed, parse_set, suite_episode_seed
from aifdrive.world import scenario, suite
from aifdrive.world.params import MODES, make_params

KNOT_STEPS = 5
N_CANDIDATES = 1024
N_ELITE = 48
N_ITERS = 10
PENALTY_STEPS = 1000.0


def make_scorer(n_steps: int, margin_m: float):
    """The candidates' scores; the world is an argument, so that one compiled scorer serves every world."""
    interp = planner.knot_interpolation(n_steps, KNOT_STEPS)  # the planner's own noise interpolation

    def score(knots, s0, keys, env):
        """(steps to the goal or a penalty, closest footprint distance [m], passed) of one candidate."""
        actions = interp @ knots

        def body(carry, x):
            s, closest = carry
            key, a = x
            _, s2, _, _, _, _ = scenario.step(key, s, a, env)
            d = scenario.ped_distance_m(s2.ego_xy_m, s2.ped, env)
            live = ~(s.collided | s.reached_goal)
            return (s2, jnp.where(live, jnp.minimum(closest, d), closest)), None

        (s_f, closest), _ = jax.lax.scan(body, (s0, jnp.inf), (keys, actions))
        steps = jnp.where(s_f.reached_goal, s_f.step, n_steps + (env.goal_x_m - s_f.ego_xy_m[0]))
        bad = s_f.collided | (closest < margin_m)
        cost = jnp.where(bad, PENALTY_STEPS + steps - 10.0 * jnp.minimum(closest, margin_m), steps)
        return cost, closest, s_f.reached_goal & ~bad

    return jax.jit(jax.vmap(score, in_axes=(0, None, None, None)))


def search(key, s0, keys, score, env):
    """Cross-entropy search over knots; returns (best cost in steps, its closest distance [m], passed)."""
    n_knots = planner.knot_interpolation(int(env.max_steps), KNOT_STEPS).shape[1]
    lo = jnp.array([env.ego_accel_lon_min_mps2, -env.ego_accel_lat_max_mps2])
    hi = jnp.array([env.ego_accel_lon_max_mps2, env.ego_accel_lat_max_mps2])
    mean = jnp.zeros((n_knots, 2))
    std = jnp.broadcast_to(jnp.array([4.0, 2.0]), (n_knots, 2))
    best, best_d, best_ok = np.inf, np.nan, False
    for _ in range(N_ITERS):
        key, k = jax.random.split(key)
        cand = jnp.clip(mean + std * jax.random.normal(k, (N_CANDIDATES, n_knots, 2)), lo, hi)
        cand = cand.at[0].set(jnp.clip(mean, lo, hi))
        cost, closest, ok = score(cand, s0, keys, env)
        order = jnp.argsort(cost)[:N_ELITE]
        if float(cost[order[0]]) < best:
            best, best_d, best_ok = float(cost[order[0]]), float(closest[order[0]]), bool(ok[order[0]])
        elite = cand[order]
        mean, std = elite.mean(0), jnp.maximum(elite.std(0), 0.05)
    return best, best_d, best_ok


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("episodes", type=int)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--margin", type=float, default=1.0, help="closest footprint distance allowed [m]")
    ap.add_argument("--compare", default=None, help="an episodes.csv: print its pass times beside")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--speed-max", type=float, default=10.0, help="the ego's speed cap [m/s]")
    ap.add_argument("--suite", default=None, help="a family of world.suite: each episode in its drawn world, "
                                                  "the modes the suite's (the five and none)")
    ap.add_argument("--split", default="train", help="with --suite: train or test")
    ap.add_argument("world", nargs="*", help="world overrides key=value")
    args = ap.parse_args()
    theirs = {}
    if args.compare:
        for r in csv.DictReader(open(args.compare)):
            theirs[(r["mode"], int(r["episode"]))] = float(r["pass_time_s"]) if r["passed"] == "1" else np.nan
    pooled, pooled_theirs = [], []
    world = {"ego_speed_max_mps": args.speed_max, **parse_set(args.world)}
    modes = suite.modes(args.suite) if args.suite and args.modes == ",".join(MODES) else args.modes.split(",")
    first = make_params(modes[0], **world)
    score = make_scorer(int(first.max_steps), max(args.margin, float(first.collision_dist_m)))
    for mode in modes:
        times, other = [], []
        n = args.episodes if args.suite is None else suite.n_episodes(args.suite, mode, args.episodes)
        for i in range(n):
            if args.suite is None:
                seed = episode_seed(args.seed, mode, i)
                env = make_params(mode, **world)
            else:  # the seeds of aifdrive evaluate --suite
                seed = suite_episode_seed(args.seed, args.suite, args.split, mode, i)
                env = suite.episode_world(args.suite, args.split, seed, mode, world)
            _, s0, _, k_loop = rollout.start(jax.random.PRNGKey(seed), env)
            keys = jax.vmap(lambda k: jax.random.split(k)[1])(jax.random.split(k_loop, int(env.max_steps)))
            steps, closest, ok = search(jax.random.PRNGKey(seed + 1), s0, keys, score, env)
            t = steps * float(env.dt_s) if ok else np.nan
            times.append(t)
            other.append(theirs.get((mode, i), np.nan))
            print(f"{mode} {i:3d}: clairvoyant {t:5.1f} s (closest {closest:.2f} m)"
                  + (f", compared {other[-1]:5.1f} s" if args.compare else ""), flush=True)  # fmt: skip
        t, o = np.array(times), np.array(other)
        both = ~np.isnan(t) & ~np.isnan(o)
        line = f"== {mode}: clairvoyant PT {np.nanmean(t):.2f} s over {np.sum(~np.isnan(t))} of {len(t)}"
        if args.compare:
            line += f"; paired over {both.sum()}: clairvoyant {t[both].mean():.2f}, compared {o[both].mean():.2f} s"
        print(line, flush=True)
        pooled += list(t[both] if args.compare else t)
        pooled_theirs += list(o[both])
    print(f"== pooled: clairvoyant {np.nanmean(pooled):.2f} s" +
          (f", compared {np.mean(pooled_theirs):.2f} s" if args.compare else ""))  # fmt: skip


if __name__ == "__main__":
    main()
