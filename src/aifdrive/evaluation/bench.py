"""Wall-clock time of one full agent step (belief update + planning), the paper's table 2.

Run on one CPU core for numbers comparable across machines: ``pin_to_one_core()`` before JAX starts
(the ``aifdrive bench`` command does it), or ``taskset -c 0``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

PAPER_RESULTS = Path(__file__).resolve().parents[1] / "data" / "paper_results.json"


def pin_to_one_core() -> None:
    """Single-threaded XLA on one core. Must run before jax is imported to take full effect."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "intra_op_parallelism_threads" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1".strip()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})


def paper_ms(m: int, n: int):
    """(mean, se) of the paper's RTX 3090 time for M, N, or None."""
    table = json.loads(PAPER_RESULTS.read_text())["planning_step_ms_rtx3090"]
    v = table.get(f"M{m}_N{n}")
    return tuple(v) if v else None


def check_grid(ms, ns) -> None:
    """ValueError naming the --m / --n value whose agent cannot be built, before anything compiles."""
    from aifdrive.agents import active_inference

    for m in ms:
        for n in ns:
            try:
                active_inference.make_params(n_policies=m, n_particles=n)
            except ValueError as err:
                raise ValueError(f"--m {m} --n {n}: {err}") from None


def time_agent_step(m: int, n: int, *, repeats: int = 50, seed: int = 0, **agent_overrides) -> dict:
    """Median / p10 / p90 [ms] of one jitted ``act`` (compile excluded) for M policies and N particles."""
    import jax
    import numpy as np

    from aifdrive.agents import active_inference
    from aifdrive.world import scenario
    from aifdrive.world.params import make_params

    env = make_params("random")
    agent = active_inference.make(env, n_policies=m, n_particles=n, **agent_overrides)
    # the parameters are arguments, as in the evaluation harness (one program for every parameter value); what
    # that costs against compile-time constants, and where: docs/experiments.md, "What does one compiled program buy?"
    act = jax.jit(agent.act)
    params = jax.device_put(agent.params)
    key = jax.random.PRNGKey(seed)
    obs, _ = scenario.reset(key, env)
    state = agent.init(key, params)
    t0 = time.perf_counter()
    jax.block_until_ready(act(key, state, obs, params))
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(repeats):
        k = jax.random.fold_in(key, i)
        t0 = time.perf_counter()
        _, state, _ = jax.block_until_ready(act(k, state, obs, params))
        times.append((time.perf_counter() - t0) * 1e3)
    t = np.asarray(times)
    paper = paper_ms(m, n)
    return {
        "M": m, "N": n, "median_ms": float(np.median(t)), "p10_ms": float(np.percentile(t, 10)),
        "p90_ms": float(np.percentile(t, 90)), "repeats": repeats, "compile_s": compile_s,
        "paper_ms": paper[0] if paper else None, "paper_se_ms": paper[1] if paper else None,
    }  # fmt: skip


def format_table(rows: list[dict]) -> str:
    lines = ["| M | N | median [ms] | p10-p90 [ms] | paper RTX 3090 [ms] |", "|---|---|---|---|---|"]
    for r in rows:
        paper = f"{r['paper_ms']:.2f} ± {r['paper_se_ms']:.2f}" if r["paper_ms"] is not None else "—"
        lines.append(f"| {r['M']} | {r['N']} | {r['median_ms']:.2f} | {r['p10_ms']:.2f}-{r['p90_ms']:.2f} | {paper} |")
    return "\n".join(lines)
