"""How the Conditional Reset changes the car's arrival: speed and belief at the first sighting.

For the first N episodes of each mode of ``aifdrive evaluate --seed 0`` (our agent at the defaults, agent
parameters after ``--``), runs the episode with the reset on and off and prints, per mode, the means over
the episodes in which the pedestrian comes into view: the ego's speed [m/s] and x [m] at the first step
the pedestrian is visible, and B_t(z_p) one step before. One core.

    python benchmarks/reset_sighting.py 20
    python benchmarks/reset_sighting.py 20 -- b0=0.4
"""

from __future__ import annotations

import sys

from aifdrive.evaluation.bench import pin_to_one_core

pin_to_one_core()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from aifdrive.agents import active_inference  # noqa: E402
from aifdrive.evaluation import rollout  # noqa: E402
from aifdrive.evaluation.spec import episode_seed, parse_set  # noqa: E402
from aifdrive.world.params import MODES, make_params  # noqa: E402


def at_first_sighting(ep: rollout.Episode) -> tuple[float, float, float] | None:
    """(speed [m/s], ego x [m], B_t(z_p) one step before) at the first step the pedestrian is in view."""
    seen = np.flatnonzero(ep.state.ped_visible & ep.alive)
    if seen.size == 0:
        return None
    t = int(seen[0])
    speed_mps = float(np.hypot(*ep.state.ego_v_mps[t]))
    return speed_mps, float(ep.state.ego_xy_m[t, 0]), float(ep.info["presence_belief"][t - 1])


def main(argv: list[str]) -> None:
    n = int(argv[0])
    agent_kw = parse_set(argv[argv.index("--") + 1 :] if "--" in argv else [])
    for reset in (True, False):
        agent = active_inference.make(make_params("random"), **{**agent_kw, "use_conditional_reset": reset})
        for mode in MODES:
            env = make_params(mode)
            run = jax.jit(lambda k, env=env: rollout.episode(k, agent, env, keep_info=True))
            keys = [jax.random.PRNGKey(episode_seed(0, mode, i)) for i in range(n)]
            rows = [at_first_sighting(jax.tree.map(np.asarray, run(k))) for k in keys]
            v, x, b = np.array([r for r in rows if r is not None]).T
            print(f"reset {'on ' if reset else 'off'} {mode:24s} n {v.size:3d}  speed {v.mean():5.2f} m/s  "
                  f"x {x.mean():5.2f} m  B_t(z_p) {b.mean():.2f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
