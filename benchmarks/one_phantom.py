"""What one phantom detection does to our agent on the empty road of the paper's world: the same seeds driven
with no phantom and with a single phantom at one step and place (``evaluation.scripted``; every other
observation the perfect sensor's), paired by seed.

    python benchmarks/one_phantom.py [N_SEEDS] [-- agent overrides KEY=VALUE ...]

Prints, for each phantom (step, place), the mean time to the goal with and without it (a run that does not
arrive within 15 s counted at 15 s), the paired difference and its standard error, and the share of seeds
whose lowest speed falls by more than 3 m/s. Clean runs differ between seeds, so the paired difference is the
number to read.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from aifdrive.agents import active_inference
from aifdrive.evaluation import scripted
from aifdrive.evaluation.spec import parse_set
from aifdrive.world.params import make_params

N_STEPS = 150
# in the ego lane just past the truck's far end (where the hidden pedestrian would step out), in the oncoming
# lane far ahead and beside the car, and off the road beyond the far edge
PLACES = {"lane past the truck": (15.0, -1.0), "oncoming lane ahead": (30.0, 3.5), "oncoming lane beside": (-5.0, 3.5),
          "off the road": (30.0, 8.0)}  # fmt: skip
STEPS = (10, 20, 30)  # the car at about x = -15, -5 and 5 m


def main(argv: list[str]) -> None:
    own, rest = (argv[: argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    n_seeds = int(own[0]) if own else 16
    env = make_params("none")
    agent = active_inference.make(env, **parse_set(rest))
    run = scripted.closed_loop(agent, N_STEPS)
    keys = jax.random.split(jax.random.PRNGKey(0), n_seeds)
    clean = run.batched(keys, agent.params, scripted.script(N_STEPS))
    t_clean = scripted.time_to_goal_s(clean, env)
    print(f"{n_seeds} seeds, no phantom: time to goal {t_clean.mean():.2f} s (min {t_clean.min():.1f}, max {t_clean.max():.1f})")
    print("| phantom at | step | time to goal [s] | paired difference [s] | seeds braking > 3 m/s |")
    print("|---|---|---|---|---|")
    for name, xy in PLACES.items():
        for step in STEPS:
            tr = run.batched(keys, agent.params, scripted.script(N_STEPS, phantoms={step: xy}))
            t = scripted.time_to_goal_s(tr, env)
            d = t - t_clean
            brake = (tr.ego_v_mps[:, :, 0].min(-1) < clean.ego_v_mps[:, :, 0].min(-1) - 3.0).mean()
            se = d.std(ddof=1) / np.sqrt(n_seeds)
            print(f"| {name} {xy} | {step} | {t.mean():.2f} | {d.mean():+.2f} ± {se:.2f} | {brake:.2f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
