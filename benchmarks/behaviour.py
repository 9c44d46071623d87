"""Collision rate and pass time per mode for one agent configuration (issue 4's behaviour check).

    python benchmarks/behaviour.py --episodes 20 [--agent active_inference] [key=value ...]

Episodes are ``rollout.outcome`` while-loops mapped over a batch of seeds; the same seeds for every mode and
configuration (episode i of every mode uses seed base_seed + i).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from aifdrive.agents import active_inference
from aifdrive.evaluation import rollout
from aifdrive.world.params import MODES, make_params


def parse_value(v: str):
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(v.lower(), v)


def evaluate(overrides: dict, modes, episodes: int, seed: int, batch: int):
    rows = {}
    for mode in modes:
        env = make_params(mode)
        agent = active_inference.make(env, **overrides)
        # one episode after another, each stopping when it ends (as the evaluation harness runs them)
        fn = jax.jit(lambda keys: jax.lax.map(lambda k: rollout.outcome(k, agent, env), keys))
        res = []
        for start in range(0, episodes, batch):
            keys = jax.vmap(jax.random.PRNGKey)(np.arange(seed + start, seed + min(start + batch, episodes)))
            res.append(jax.tree.map(np.asarray, fn(keys)))
        r = {k: np.concatenate([x[k] for x in res]) for k in res[0]}
        rows[mode] = {
            "collision_rate": float(r["collided"].mean()),
            "timeout_rate": float(r["timed_out"].mean()),
            "pass_time_s": float(np.nanmean(r["pass_time_s"])) if r["passed"].any() else None,
            "min_distance_m": float(np.mean(r["min_distance_m"][~r["collided"]])) if (~r["collided"]).any() else None,
            "n": int(len(r["collided"])),
        }
        print(mode, rows[mode], flush=True)
    pooled_cr = float(np.mean([rows[m]["collision_rate"] for m in modes]))
    pts = [rows[m]["pass_time_s"] for m in modes if rows[m]["pass_time_s"] is not None]
    rows["pooled"] = {"collision_rate": pooled_cr, "pass_time_s": float(np.mean(pts)) if pts else None}
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--batch", type=int, default=10)
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("overrides", nargs="*", help="agent parameters, key=value")
    a = ap.parse_args()
    overrides = {k: parse_value(v) for k, v in (o.split("=", 1) for o in a.overrides)}
    t0 = time.time()
    rows = evaluate(overrides, a.modes.split(","), a.episodes, a.seed, a.batch)
    print(json.dumps({"overrides": overrides, "rows": rows, "wall_s": round(time.time() - t0, 1)}))


if __name__ == "__main__":
    main()
