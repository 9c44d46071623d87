"""Where our agent times out in sudden stop, does any pass exist from where the car stands?

For every timed-out episode of ``aifdrive evaluate --seed 0``'s first N sudden-stop episodes (agent
parameters after ``--``), the car's final state is taken and a family of open-loop manoeuvres is driven
through the world's own kinematics (``scenario.ego_step``): a constant longitudinal acceleration of 0.5-3
m/s^2, the full lateral acceleration to one side for k steps, then the lateral speed taken out. The
pedestrian stands where the episode left it. A manoeuvre passes when the car gets 5 m beyond the pedestrian
with its footprint farther than ``collision_dist_m`` throughout; the closest approach of the first one found
is printed. A run that timed out beyond the pedestrian is reported as not blocked. ``--ego-y Y`` moves the car to lateral position Y first: would it pass had it stopped there?
The car cannot reverse (speed in [0, max]), so "None" means no pass at all for this car. Each line also
gives the room on each side: the lateral gap from the footprint to the pedestrian with the car as far
right or left as it goes without the edge cost (a pass on that side needs more than ``collision_dist_m``,
and at speed v the speed margin's v / ``margin_speed_mps`` x ``safety_margin_m`` on top). World parameters
come after N, agent parameters after ``--`` (as ``benchmarks/world_variants.py``).

    python benchmarks/sudden_stop_oracle.py 20
    python benchmarks/sudden_stop_oracle.py 20 --ego-y -0.75   # stopped at the right edge instead
    python benchmarks/sudden_stop_oracle.py 3,11,23            # these episodes only
    python benchmarks/sudden_stop_oracle.py 120 ego_point_mass=true -- lateral_primitive_share=0.16 \
        surge_until_settled=true ahead_absorbing=false
"""

from __future__ import annotations

import itertools
import sys

from aifdrive.evaluation.bench import pin_to_one_core

pin_to_one_core()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from aifdrive.agents import active_inference  # noqa: E402
from aifdrive.evaluation import rollout  # noqa: E402
from aifdrive.evaluation.spec import episode_seed, parse_set  # noqa: E402
from aifdrive.world import geometry, scenario  # noqa: E402
from aifdrive.world.params import make_params  # noqa: E402

MODE = "sudden_stop"
A_LON_MPS2 = (0.5, 1.0, 2.0, 3.0)
LAT_STEPS = (5, 10, 15, 20, 30, 60)
MAX_STEPS = 80


def first_pass(xy_m, v_mps, ped_xy_m, env, step):
    """(a_lon, side, k, closest footprint distance [m]) of the first manoeuvre that passes, or None.
    ``step(xy, v, action, ped_xy)`` -> (xy, v, footprint distance to ped_xy)."""
    a_lat_max = env.ego_accel_lat_max_mps2
    ped = jnp.asarray(ped_xy_m, jnp.float32)
    for a_lon, side, k_lat in itertools.product(A_LON_MPS2, (-1.0, 1.0), LAT_STEPS):
        p, v, closest = jnp.asarray(xy_m), jnp.asarray(v_mps), np.inf
        for t in range(MAX_STEPS):
            vy = float(v[1])
            a_lat = side * a_lat_max if t < k_lat else -np.sign(vy) * min(abs(vy) / env.dt_s, a_lat_max)
            p, v, dist_m = step(p, v, jnp.array([a_lon, a_lat], jnp.float32), ped)
            closest = min(closest, float(dist_m))
            if closest <= env.collision_dist_m:
                break
            if float(p[0]) > ped_xy_m[0] + 5.0:
                return a_lon, side, k_lat, round(closest, 2)
    return None


def main(argv: list[str]) -> None:
    first, rest = argv[0], argv[1:]  # N (the first N episodes) or a list "i,j,k"
    episodes = [int(e) for e in first.split(",")] if "," in first else range(int(first))
    ego_y = None
    if "--ego-y" in rest:
        i = rest.index("--ego-y")
        ego_y, rest = float(rest[i + 1]), rest[:i] + rest[i + 2 :]
    cut = rest.index("--") if "--" in rest else len(rest)
    world, agent_kw = parse_set(rest[:cut]), parse_set(rest[cut + 1 :])
    agent = active_inference.make(make_params("random", **world), **agent_kw)
    env = make_params(MODE, **world)
    half_w, edge_m = 0.5 * env.ego_width_m, agent.params.prefs.edge_margin_m  # no edge cost inside these
    lowest_y, highest_y = env.road_right_edge_y_m + half_w + edge_m, env.road_left_edge_y_m - half_w - edge_m
    run = jax.jit(lambda k: rollout.episode(k, agent, env, keep_info=False))
    @jax.jit
    def step(xy, v, a, ped_xy):  # the world's kinematics, and its footprint distance (as ped_distance_m)
        xy, v, _ = scenario.ego_step(xy, v, a, env)
        return xy, v, geometry.point_box_distance(ped_xy, xy, scenario.ego_size(env))

    n_to = n_pass = 0
    for i in episodes:
        ep = jax.tree.map(np.asarray, run(jax.random.PRNGKey(episode_seed(0, MODE, i))))
        last, s = np.where(ep.alive)[0][-1], ep.state
        if s.reached_goal[last] or s.collided[last]:
            continue
        xy, v = s.ego_xy_m[last].copy(), s.ego_v_mps[last]
        if ego_y is not None:
            xy[1] = ego_y
        ped = (float(s.ped.x_m[last]), float(s.ped.y_m[last]))
        gap = ped[0] - xy[0] - 0.5 * env.ego_length_m
        if gap < 0:  # already beyond the pedestrian: it timed out on the way to the goal, not blocked
            print(f"episode {i:3d}: car at x = {xy[0]:.2f} m, past the pedestrian: not blocked", flush=True)
            continue
        found = first_pass(xy, v, ped, env, step)
        n_to, n_pass = n_to + 1, n_pass + (found is not None)
        room_right, room_left = ped[1] - lowest_y - half_w, highest_y - half_w - ped[1]
        print(f"episode {i:3d}: car ({xy[0]:.2f}, {xy[1]:.2f}) m, pedestrian ({ped[0]:.2f}, {ped[1]:.2f}) m, "
              f"bumper gap {gap:.2f} m, room right {room_right:.2f} / left {room_left:.2f} m, car on the "
              f"{'left' if xy[1] > ped[1] else 'right'}, pass {found}", flush=True)  # fmt: skip
    print(f"{n_pass} of {n_to} runs that timed out behind the pedestrian have a pass")


if __name__ == "__main__":
    main(sys.argv[1:])
