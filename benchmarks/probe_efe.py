"""One planning step of our agent, taken apart: where the car stands at a time of an episode, what it plans,
and what the collision risk of a few fixed candidates is made of, particle class by class.

The episode is ``aifdrive evaluate --seed 0``'s episode EPISODE of MODE, or with EPISODE ``seed=S`` the
episode of ``aifdrive run --mode MODE --seed S``; world parameters after the time,
agent parameters after ``--`` (as ``benchmarks/world_variants.py``). At T_S the agent's own step is
repeated (belief update with the standing prior, injection, rollouts) and every candidate is scored by its
cost function; the filter's lateral velocity is printed as weighted quantiles beside the pedestrian's.
Classes: normal standing / normal walking (|v_y| > 0.3 m/s in the filter) / Surge / Reverse / Freeze, each
split into seen and hidden now; each class's "collision + contingency" is the risk term with only that
class's weight (what a particle reveals still judged against all the expected particles in view, as the
agent does), so the classes add up to the candidate's risk term.

    python benchmarks/probe_efe.py turning_back 7 8.0
    python benchmarks/probe_efe.py sudden_stop 2 10.0
    python benchmarks/probe_efe.py sudden_stop 2 10.0 -- margin_speed_mps=0 standing_prior=false  # without the rules
    python benchmarks/probe_efe.py sudden_stop seed=0 8.0 -- lane_std_m=2  # the default `aifdrive run`
"""

from __future__ import annotations

import sys

from aifdrive.evaluation.bench import pin_to_one_core

pin_to_one_core()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from aifdrive.agents import active_inference, efe, features, hypotheses, planner  # noqa: E402
from aifdrive.agents import belief as belief_lib  # noqa: E402
from aifdrive.agents import detections  # noqa: E402
from aifdrive.evaluation import rollout  # noqa: E402
from aifdrive.evaluation.spec import episode_seed, parse_set  # noqa: E402
from aifdrive.world import scenario  # noqa: E402
from aifdrive.world.params import make_params  # noqa: E402


def candidates(plan, horizon: int) -> dict:
    """The plan, the plan started 1, 2 and 4 steps sooner, full throttle, full brake, and swerves: full lateral
    acceleration to the left (L) or right (R) for n steps then 0.5 s back, at a constant longitudinal one.
    ``main`` adds the planner's lateral primitives (to each lateral target) at 0, 1 and 3 m/s^2, and crawls
    (``planner.crawl_profile``) that hold the lateral position."""
    out = {"plan": plan}
    for k in (1, 2, 4):
        out[f"plan {k} sooner"] = np.concatenate([plan[k:], np.repeat(plan[-1:], k, 0)])
    for name, lon in (("full throttle", 3.0), ("brake", -6.0)):
        a = np.zeros((horizon, 2), np.float32)
        a[:, 0] = lon
        out[name] = a
    for side, sign in (("L", 1.0), ("R", -1.0)):
        for lon in (1.0, 2.0):
            for n in (10, 20, 30):
                a = np.zeros((horizon, 2), np.float32)
                a[:, 0], a[:n, 1], a[n : n + 5, 1] = lon, 3.0 * sign, -3.0 * sign
                out[f"swerve {side} lon {lon:g} n {n}"] = a
    return out


def weighted_quantiles(x, w, qs=(0.1, 0.25, 0.5, 0.75, 0.9)) -> list[float]:
    """Quantiles of the particles' values x (N,) under their weights w (N,), each a particle's value."""
    order = np.argsort(x)
    cum = np.cumsum(w[order]) / max(w.sum(), 1e-12)
    return [round(float(x[order][min(np.searchsorted(cum, q), len(x) - 1)]), 2) for q in qs]


def main(argv: list[str]) -> None:
    mode, episode, t_s, rest = argv[0], argv[1], float(argv[2]), argv[3:]
    cut = rest.index("--") if "--" in rest else len(rest)
    world, agent_kw = parse_set(rest[:cut]), parse_set(rest[cut + 1 :])
    agent = active_inference.make(make_params("random", **world), **agent_kw)
    env, p = make_params(mode, **world), agent.params
    seed = int(episode.removeprefix("seed=")) if episode.startswith("seed=") else episode_seed(0, mode, int(episode))
    obs, state, k_init, k_loop = rollout.start(jax.random.PRNGKey(seed), env)
    a_state = agent.init(k_init, p)
    keys = jax.random.split(k_loop, env.max_steps)
    act = jax.jit(lambda k, st, o: agent.act(k, st, o, p))
    step = jax.jit(lambda k, s, a: scenario.step(k, s, a, env))
    probe = round(t_s / env.dt_s)
    for t in range(probe):
        k_act, k_step = jax.random.split(keys[t])
        action, a_state, _ = act(k_act, a_state, obs)
        obs, state, _, term, trunc, _ = step(k_step, state, action)
        if bool(term | trunc):
            sys.exit(f"the episode ended at step {t} (collided {bool(state.collided)}), before {t_s} s")
    k_act = jax.random.split(keys[probe])[0]
    _, after, _ = act(k_act, a_state, obs)
    # the agent's step, repeated piece by piece (active_inference.act)
    k_upd, k_inj, k_roll, _ = jax.random.split(k_act, 4)
    _, standing_s, bp = detections.settle(a_state.still_xy_m, a_state.standing_s, obs, p.env, p.belief)
    bel = belief_lib.update(k_upd, a_state.belief, obs, p.env, bp)
    ego_xy, ego_v = obs[0:2], obs[2:4]
    maneuver, onset_s = hypotheses.inject(k_inj, bel.mean.shape[0], p.hyp)
    seen = scenario.visible(ego_xy, bel.mean[:, :2], p.env)
    settled = detections.settled(standing_s, p.belief)
    speeds = hypotheses.maneuver_speeds(k_roll, bel, hypotheses.Imagined(maneuver, onset_s, seen, settled), p.hyp)
    ped_xy = hypotheses.rollout_particles(bel, speeds, p.planner.horizon, p.belief, p.env)
    w = np.asarray(jnp.exp(bel.log_w) * bel.z)
    man, seen_np = np.asarray(maneuver), np.asarray(seen)
    walking = np.abs(np.asarray(bel.mean[:, 3])) > 0.3
    normal = man == hypotheses.NORMAL
    classes = {"standing": normal & ~walking, "walking": normal & walking, "surge": man == hypotheses.SURGE,
               "reverse": man == hypotheses.REVERSE, "freeze": man == hypotheses.FREEZE}  # fmt: skip
    cands = candidates(np.asarray(after.plan_mps2), p.planner.horizon)
    inset = planner.primitive_inset_m(p.prefs)
    lateral = np.asarray(planner.lateral_primitives(ego_xy[1], ego_v[1], p.planner.horizon, p.env, inset_m=inset))
    for target, lat in zip(np.asarray(planner.lateral_targets_m(p.env, inset)), lateral):
        for lon in (0.0, 1.0, 3.0):
            cands[f"to y {target:.2f} lon {lon:g}"] = np.stack([np.full_like(lat, lon), lat], -1)
    hold = np.zeros(p.planner.horizon, np.float32)
    hold[0] = -float(ego_v[1]) / p.env.dt_s  # stop the lateral motion, then keep the lateral position
    for speed in (0.3, 0.5, 1.0, 1.5):
        cands[f"crawl {speed:g} hold y"] = np.stack([np.asarray(planner.crawl_profile(ego_v[0], speed, p.planner.horizon, p.env)), hold], -1)
    batch = jnp.asarray(np.stack(list(cands.values())))

    # the features of the whole belief, so that what a class's particle reveals is judged against the path of all the
    # expected particles in view (the agent's own reference), not of the class alone; then a class's weight only
    peds = features.pedestrian_features(ped_xy, jnp.asarray(w), p.prefs, p.env, seen, jnp.asarray(normal))
    xy, v, a = planner.rollout_ego(ego_xy, ego_v, batch, p.env)

    def scored(mask):
        terms = efe.step_terms(xy, v, a, peds._replace(weight=jnp.asarray(w * mask)), p.prefs, p.env)
        g, sums = efe.expected_free_energy(terms, p.prefs)
        return np.asarray(g), {k: np.asarray(val) for k, val in sums.items()}

    share = w / max(w.sum(), 1e-12)
    print(f"t = {t_s} s: ego at ({float(obs[0]):.2f}, {float(obs[1]):.2f}) m, v ({float(obs[2]):.2f}, {float(obs[3]):.2f}) m/s; "
          f"pedestrian at ({float(state.ped.x_m):.2f}, {float(state.ped.y_m):.2f}) m; weight seen now {share[seen_np].sum():.2f}")  # fmt: skip
    print("weight by class: " + ", ".join(f"{k} {share[v].sum():.3f}" for k, v in classes.items()))
    print(f"filter lateral velocity, weighted quantiles 10/25/50/75/90 %: {weighted_quantiles(np.asarray(bel.mean[:, 3]), share)} m/s "
          f"(the pedestrian's: {float(state.ped.vy_mps):.2f})")  # fmt: skip
    g, terms = scored(np.ones_like(w))
    for i, name in enumerate(cands):
        print(f"  {name:22s} G {g[i]:8.1f}  " + " ".join(f"{k} {terms[k][i]:.1f}" for k in terms))
    print("collision + contingency by class (nats), in the candidates' order:")
    for cname, cmask in classes.items():
        for sname, smask in (("seen", seen_np), ("hidden", ~seen_np)):
            m = cmask & smask
            if share[m].sum() < 1e-3:
                continue
            _, t_c = scored(m.astype(np.float32))
            risk = t_c["collision"] + t_c["contingency"]
            print(f"  {cname:8s} {sname:6s} weight {share[m].sum():.3f}: " + " ".join(f"{r:.1f}" for r in risk))
    print("plan, longitudinal [m/s^2]:", np.round(np.asarray(after.plan_mps2)[:12, 0], 1).tolist())


if __name__ == "__main__":
    main(sys.argv[1:])
