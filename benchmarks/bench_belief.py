"""Latency of one belief update (predict + conditional reset + likelihood + Kalman + resampling) on one CPU core.

    python benchmarks/bench_belief.py [--particles 100 300 500] [--calls 500] [--repeats 5]

The process pins itself to one core (like ``taskset -c 0``) and runs XLA single-threaded
(``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1``) before JAX starts. Each
configuration is jitted and compiled first; a call is timed up to ``block_until_ready``. Reported per
N and observation: the median over ``calls`` calls, taken as the lowest of ``repeats`` medians (the
least disturbed by other processes), and the 90th percentile of that repeat. Two observations: the
pedestrian hidden (o_p = 0, the usual case) and seen (o_p = 1: Kalman correction and births).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

if "jax" in sys.modules:
    raise RuntimeError("run this benchmark as a script: XLA flags must be set before JAX starts")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
                           " intra_op_parallelism_threads=1").strip()  # fmt: skip

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from aifdrive.agents import belief as bl  # noqa: E402
from aifdrive.agents import prior  # noqa: E402
from aifdrive.world.params import make_params  # noqa: E402

OBS = {
    "hidden": [0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # ego at x = 0: part of the shadow resolved
    "seen": [5.0, 0.0, 10.0, 0.0, 0.0, 0.0, 1.0, 12.0, -1.5, 0.0],
}


def time_update(n: int, obs_name: str, calls: int, repeats: int):
    env = make_params("none")
    bp = bl.BeliefParams(n_particles=n)
    update = jax.jit(lambda k, b, o: bl.update(k, b, o, env, bp))
    belief = prior.init(jax.random.PRNGKey(0), env, bp)
    obs = jnp.asarray(OBS[obs_name], jnp.float32)
    keys = list(jax.random.split(jax.random.PRNGKey(1), calls))
    jax.block_until_ready(update(keys[0], belief, obs))  # compile
    best = None
    for _ in range(repeats):
        ts = np.empty(calls)
        for i, k in enumerate(keys):
            t0 = time.perf_counter()
            jax.block_until_ready(update(k, belief, obs))
            ts[i] = time.perf_counter() - t0
        if best is None or np.median(ts) < np.median(best):
            best = ts
    return 1e3 * np.median(best), 1e3 * np.percentile(best, 90)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, nargs="+", default=[100, 300, 500])
    ap.add_argument("--calls", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {platform.processor() or platform.machine()}, "
          f"cores allowed: {sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else '?'}")  # fmt: skip
    print(f"one belief update, jitted, median of {args.calls} calls (best of {args.repeats} repeats) [ms]\n")
    print("|   N | o_p = 0 median | o_p = 0 p90 | o_p = 1 median | o_p = 1 p90 |")
    print("|----:|---------------:|------------:|---------------:|------------:|")
    for n in args.particles:
        (m0, p0), (m1, p1) = (time_update(n, o, args.calls, args.repeats) for o in ("hidden", "seen"))
        print(f"| {n:3d} | {m0:14.3f} | {p0:11.3f} | {m1:14.3f} | {p1:11.3f} |")


if __name__ == "__main__":
    main()
