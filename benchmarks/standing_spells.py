"""How long does a pedestrian who stops in view stand before it walks again? The standing spells of the world's
pedestrians on a split of the scenario suite, and a cure-rate gamma fit of their durations: the agent's
standing prior (``BeliefParams.stay_prob``, ``stand_shape``, ``stand_scale_s``; refit it here for another world).

    python benchmarks/standing_spells.py [--suite varied] [--split train] [--episodes-per-mode 133]
                                         [--ego-speed 4.0] [--seconds 20]

Each episode of the five behaviour modes draws its world as a suite run does (``suite.episode_world`` of the
seed ``spec.suite_episode_seed(0, ...)``), and its pedestrian (``pedestrian.sample``, keyed from ``PRNGKey(seed)``)
moves against an ego that drives at ``--ego-speed`` from its start, for ``--seconds`` (no collision ends it).
A spell is a run of steps after the pedestrian's activation with |vy| < 0.1 m/s that begins in view of the
ego's eye; it ends when the pedestrian moves again (an event) or at the end (censored).

Prints the spells per mode, the Kaplan-Meier survival at a few durations, and the maximum-likelihood fit of

    S(tau) = pi + (1 - pi) Q(k, tau / theta)    (Q: the gamma's upper regularised incomplete function)

whose hazard h(tau) = (1 - pi) f(tau) / S(tau) starts near 0, peaks and decays to 0 as the spell outlasts the
pauses: after tau the chance of walking again within the next seconds is (S(tau) - S(tau + dt)) / S(tau).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from scipy import optimize, special

from aifdrive.evaluation.spec import suite_episode_seed
from aifdrive.world import pedestrian, scenario, suite as suite_lib, worlds
from aifdrive.world.params import MODES

MOVING_MPS = 0.1


def tracks(suite: str, split: str, n: int, ego_speed_mps: float, n_steps: int):
    """Per mode: (vy (E, T), in view (E, T), active (E, T)) of the pedestrians of ``n`` episodes."""
    out = {}
    for mode in MODES:
        seeds = [suite_episode_seed(0, suite, split, mode, i) for i in range(n)]
        env = worlds.stack([suite_lib.episode_world(suite, split, s, mode) for s in seeds])
        keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds, jnp.uint32))
        out[mode] = jax.tree.map(np.asarray, _run(keys, env, ego_speed_mps, n_steps))
    return out


def _run(keys, env, ego_speed_mps: float, n_steps: int):
    def one(key, p):
        k0, k = jax.random.split(key)
        ped0 = pedestrian.sample(k0, p)

        def body(ped, t):
            ego_x = p.ego_x0_m + ego_speed_mps * p.dt_s * t
            ped = pedestrian.step(jax.random.fold_in(k, t), ped, ego_x, p)
            ego = pedestrian.eye_xy(jnp.stack([ego_x, p.ego_y0_m]), p)
            seen = ped.exists & scenario.visible(ego, jnp.stack([ped.x_m, ped.y_m]), p)
            return ped, (ped.vy_mps, seen, ped.active & ped.exists)

        return jax.lax.scan(body, ped0, jnp.arange(n_steps))[1]

    return jax.jit(jax.vmap(one))(keys, env)


def spells(vy, seen, active, dt_s: float):
    """(durations [s], ended (bool)) of the standing spells that begin in view after activation."""
    dur, ended = [], []
    for v, s, a in zip(vy, seen, active):
        still = (np.abs(v) < MOVING_MPS) & a
        t = 0
        while t < len(v):
            if still[t] and s[t] and (t == 0 or not still[t - 1]):
                end = t
                while end < len(v) and still[end]:
                    end += 1
                dur.append((end - t) * dt_s)
                ended.append(end < len(v))
                t = end
            t += 1
    return np.asarray(dur), np.asarray(ended, bool)


def kaplan_meier(dur, ended, at):
    """S(tau) at each of ``at``."""
    order = np.argsort(dur)
    d, e = dur[order], ended[order]
    s, out, i = 1.0, [], 0
    for tau in at:
        while i < len(d) and d[i] <= tau:
            at_risk = len(d) - i
            if e[i]:
                s *= 1.0 - 1.0 / at_risk
            i += 1
        out.append(s)
    return np.asarray(out)


def fit_cure_gamma(dur, ended):
    """ML (pi, k, theta) of S = pi + (1 - pi) Q(k, tau / theta) on right-censored spells."""

    def nll(z):
        pi, k, theta = special.expit(z[0]), np.exp(z[1]), np.exp(z[2])
        x = np.maximum(dur, 1e-3) / theta
        log_f = (k - 1) * np.log(x) - x - special.gammaln(k) - np.log(theta)
        surv = pi + (1 - pi) * special.gammaincc(k, x)
        return -(np.sum(np.log1p(-pi) + log_f[ended]) + np.sum(np.log(np.maximum(surv[~ended], 1e-300))))

    z = optimize.minimize(nll, np.array([0.0, 0.5, 0.0]), method="Nelder-Mead", options={"maxiter": 4000}).x
    return special.expit(z[0]), np.exp(z[1]), np.exp(z[2])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="varied")
    ap.add_argument("--split", default="train")
    ap.add_argument("--episodes-per-mode", type=int, default=133)
    ap.add_argument("--ego-speed", type=float, default=4.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    a = ap.parse_args()
    dt_s = 0.1
    data = tracks(a.suite, a.split, a.episodes_per_mode, a.ego_speed, int(round(a.seconds / dt_s)))
    at = (0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0)
    all_d, all_e = [], []
    print(f"{a.suite} {a.split}, {a.episodes_per_mode} episodes a mode, ego at {a.ego_speed} m/s for {a.seconds} s")
    print("| mode | spells | walked on | median walked-on spell [s] | " + " | ".join(f"S({t:g} s)" for t in at) + " |")
    print("|---|---|---|---|" + "---|" * len(at))
    for mode, (vy, seen, active) in data.items():
        d, e = spells(vy, seen, active, dt_s)
        all_d.append(d), all_e.append(e)
        med = f"{np.median(d[e]):.2f}" if e.any() else "-"
        km = " | ".join(f"{s:.2f}" for s in kaplan_meier(d, e, at)) if len(d) else " | ".join("-" for _ in at)
        print(f"| {mode} | {len(d)} | {int(e.sum())} | {med} | {km} |")
    d, e = np.concatenate(all_d), np.concatenate(all_e)
    print(f"| all | {len(d)} | {int(e.sum())} | {np.median(d[e]):.2f} | " + " | ".join(f"{s:.2f}" for s in kaplan_meier(d, e, at)) + " |")
    pi, k, theta = fit_cure_gamma(d, e)
    fit = [pi + (1 - pi) * special.gammaincc(k, t / theta) for t in at]
    print(f"\ncure-rate gamma: pi = {pi:.3f} (never walks on), k = {k:.2f}, theta = {theta:.3f} s "
          f"(mean pause {k * theta:.2f} s); S: " + ", ".join(f"{t:g} s {s:.2f}" for t, s in zip(at, fit)))
    for tau in (0.5, 1.0, 2.0, 3.0):
        s0, s1 = pi + (1 - pi) * special.gammaincc(k, tau / theta), pi + (1 - pi) * special.gammaincc(k, (tau + 4.0) / theta)
        print(f"  stood {tau:g} s: walks on within the next 4 s with probability {(s0 - s1) / s0:.3f}")


if __name__ == "__main__":
    main()
