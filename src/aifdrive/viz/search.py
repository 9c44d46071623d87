"""Which episode shows what: the runs behind the paper's figures and the seed search that picks them.

- ``Run``, ``run_many``: episodes of any agent, batched as one jitted ``vmap`` over (key, agent
  parameters, world parameters) of ``rollout.episode``, so configurations that differ only in parameter
  values (rho_H, B0, mode, activation distance) share one compilation and one batch;
- ``to_trace``: one episode as a trace (dict of per-step NumPy columns, trace.csv names, plus
  ``presence_belief`` when the agent has one) cut at the episode's end, with its outcome from
  ``rollout.metrics``; ``quote``: the numbers of a trace that figures.json records;
- ``make_all(out_dir, seed)`` (``aifdrive figures``): searches a few seeds per figure for the episode
  that shows the paper's point, draws it with ``viz.figures``, and records in figures.json which seed it
  found (or that none did).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import numpy as np

from aifdrive import io as aio
from aifdrive.agents import registry
from aifdrive.agents.base import Agent
from aifdrive.evaluation import executor, rollout, trace
from aifdrive.viz import figures
from aifdrive.world import scenario
from aifdrive.world.params import MODE_NAMES, EnvParams, make_params

# ------------------------------------------------------------------------------------------ running


@dataclass(frozen=True)
class Run:
    """One episode to run: agent by name with overrides, world mode with overrides, seed."""

    agent: str
    seed: int
    mode: str = "random"
    agent_overrides: Mapping[str, Any] = field(default_factory=dict)
    env_overrides: Mapping[str, Any] = field(default_factory=dict)
    label: str = ""

    def env(self, max_steps: int | None = None) -> EnvParams:
        kw = dict(self.env_overrides)
        if max_steps is not None:
            kw["max_steps"] = int(max_steps)
        return make_params(self.mode, **kw)

    def build(self, max_steps: int | None = None) -> Agent:
        return registry.make(self.agent, self.env(max_steps), **dict(self.agent_overrides))


_JITTED: dict = {}


def _batch_fn(agent, max_steps: int):
    """jit(vmap over (key, params, env) of one episode with its info), cached per agent code."""
    key = (agent.init, agent.act, max_steps)  # reactive and rule-based share one
    if key not in _JITTED:

        def one(k, params, env):
            ep = rollout.episode(k, Agent(agent.name, params, agent.init, agent.act), env, keep_info=True, max_steps=max_steps)
            return ep.state, ep.action_mps2, ep.alive, ep.info

        _JITTED[key] = jax.jit(jax.vmap(one))
    return _JITTED[key]


def _structure(agent) -> tuple:
    leaves, treedef = jax.tree.flatten(agent.params)
    return agent.name, agent.act, treedef, tuple(np.shape(x) for x in leaves)


def run_many(runs: Sequence[Run], *, max_steps: int | None = None, batch_size: int = 8) -> list[dict]:
    """Run every episode; returns one trace per run (same order). Runs whose agents share code and
    parameter structure go together in batches of ``batch_size`` (a short batch is padded by repeating
    its last run, so every batch has one shape and one compilation)."""
    built = [(r, r.build(max_steps), r.env(max_steps)) for r in runs]
    groups: dict[tuple, list[int]] = {}
    for i, (_, agent, _) in enumerate(built):
        groups.setdefault(_structure(agent), []).append(i)
    out: list[dict | None] = [None] * len(runs)
    for idx in groups.values():
        for b0 in range(0, len(idx), batch_size):
            chunk = idx[b0 : b0 + batch_size]
            padded = chunk + [chunk[-1]] * (batch_size - len(chunk))
            agent = built[padded[0]][1]
            n = int(max_steps if max_steps is not None else built[padded[0]][2].max_steps)
            stack = lambda *xs: np.stack([np.asarray(x) for x in xs])  # NumPy: no weak types, one signature
            keys = jax.numpy.stack([jax.random.PRNGKey(built[i][0].seed) for i in padded])
            params = jax.tree.map(stack, *[built[i][1].params for i in padded])
            envs = jax.tree.map(stack, *[built[i][2] for i in padded])
            states, actions, alive, infos = jax.tree.map(np.asarray, _batch_fn(agent, n)(keys, params, envs))
            for j, i in enumerate(chunk):
                pick = lambda a: a[j]
                out[i] = to_trace(jax.tree.map(pick, states), jax.tree.map(pick, infos), built[i][2], alive[j],
                                  actions[j], run=built[i][0])  # fmt: skip
    return out  # type: ignore[return-value]


def _info_fn():
    if "info" not in _JITTED:
        _JITTED["info"] = jax.jit(jax.vmap(scenario.info, in_axes=(0, None)))
    return _JITTED["info"]


def _metrics_fn():
    """jit of ``rollout.metrics`` of stacked states (S+1, ...) with their ``alive`` mask (S+1,)."""
    if "metrics" not in _JITTED:
        ep = lambda states, alive: rollout.Episode(state=states, obs=None, action_mps2=None, alive=alive, info={})
        _JITTED["metrics"] = jax.jit(lambda states, alive, env: rollout.metrics(ep(states, alive), env))
    return _JITTED["metrics"]


def to_trace(states, infos: Mapping, env: EnvParams, alive=None, actions=None, run: Run | None = None) -> dict:
    """One episode (stacked NumPy ``EnvState`` and agent info) as a trace: trace.csv columns up to the
    episode's end, ``speed_mps``, ``presence_belief`` (when the agent has one), the raw ``states`` /
    ``infos`` (cut to the same rows, for the animation), its ``outcome`` (``trace.outcome_label``) and
    ``min_distance_m`` (``rollout.metrics``), ``mode``, ``seed``, ``label``."""
    n = trace.episode_length(states, int(env.max_steps))
    if alive is not None:
        n = min(n, int(np.sum(alive)))
    info = jax.tree.map(lambda a: np.asarray(a)[:n], _info_fn()(states, env))  # trace.state_rows, jitted
    host = jax.tree.map(lambda a: np.asarray(a)[:n], states)
    tr: dict = {"step": host.step, "ego_x_m": host.ego_xy_m[:, 0], "ego_y_m": host.ego_xy_m[:, 1],
                "ego_vx_mps": host.ego_v_mps[:, 0], "ego_vy_mps": host.ego_v_mps[:, 1],
                **{k: info[k] for k in trace.TRACE_COLUMNS if k in info}}  # fmt: skip
    tr["speed_mps"] = np.hypot(tr["ego_vx_mps"], tr["ego_vy_mps"])
    total = len(np.asarray(states.step))

    def cut(a):
        a = np.asarray(a)[:n].copy()
        if n == total and n > 1:  # rollout pads the info of the final state with zeros: repeat the one before
            a[-1] = a[-2]
        return a

    tr["states"] = jax.tree.map(lambda a: np.asarray(a)[:n], states)
    tr["infos"] = {k: cut(v) for k, v in infos.items()}
    if "presence_belief" in infos:
        tr["presence_belief"] = tr["infos"]["presence_belief"]
    tr["actions_mps2"] = None if actions is None else np.asarray(actions)[:n]
    m = _metrics_fn()(states, np.arange(total) < n, env)
    tr["outcome"] = trace.outcome_label(bool(m["collided"]), bool(m["passed"]))
    tr["mode"] = MODE_NAMES[int(tr["ped_mode"][0])] if tr["ped_exists"][0] else "none"
    tr["seed"] = None if run is None else run.seed
    tr["label"] = "" if run is None else run.label
    tr["t_end_s"] = float(tr["t_s"][-1])
    tr["min_distance_m"] = float(m["min_distance_m"])
    return tr


def quote(tr: Mapping) -> dict:
    """The numbers of a trace that figures.json records."""
    out = {k: tr[k] for k in ("label", "seed", "mode", "outcome", "t_end_s", "min_distance_m")}
    out["min_speed_mps"] = float(np.min(tr["speed_mps"]))
    out["max_speed_mps"] = float(np.max(tr["speed_mps"]))
    if "presence_belief" in tr:
        b = tr["presence_belief"]
        seen = np.flatnonzero(tr["ped_visible"] > 0)
        out["belief_start"] = float(b[0])
        out["belief_min_before_seen"] = float(np.min(b[: seen[0]] if seen.size else b))
        out["t_first_seen_s"] = float(tr["t_s"][seen[0]]) if seen.size else None
    return out


# ------------------------------------------------------------------------------------------ make_all

RHO_VALUES = (0.0, 0.1, 0.3, 0.8)  # figure 5
B0_VALUES = (0.0, 0.2, 0.4, 1.0)  # figure 6
FIG4_B0 = 0.4  # the paper's figure 4a starts near 0.4
FIG4_ON, FIG4_OFF = dict(b0=FIG4_B0), dict(b0=FIG4_B0, use_conditional_reset=False)  # with and without the reset
# figure 7's two pedestrians: an early one (hesitant, activated 25 m ahead of the ego) and a late one
# (sudden appearance, activated 10 m ahead): the ends of the paper's activation ranges
FIG7_CASES = (
    ("early: hesitant, d_act = 25 m", "hesitant", {"hes_d_act_lo_m": 25.0, "hes_d_act_hi_m": 25.0}),
    ("late: sudden appearance, d_act = 10 m", "sudden_appearance", {"sa_d_act_lo_m": 10.0, "sa_d_act_hi_m": 10.0}),
)
SEARCH_SEEDS = 8


def _aif(seed: int, label: str = "", **overrides) -> Run:
    return Run("active_inference", seed, "random", dict(overrides), {}, label)


def _collided(tr) -> bool:
    return tr["outcome"] == "collided"


def _passed(tr) -> bool:
    return tr["outcome"] == "passed"


def _pick(seeds: Sequence[int], score) -> int:
    """The first seed with the highest score."""
    return seeds[int(np.argmax([score(s) for s in seeds]))]


class _Episodes:
    """The episodes of one ``make_all``, each run once (batched with those asked for together) and kept by its
    identity (agent, seed, mode, overrides); ``base`` are the overrides of every active-inference run."""

    def __init__(self, base: Mapping[str, Any], max_steps: int | None, batch_size: int):
        self.base, self.max_steps, self.batch_size, self._done = dict(base), max_steps, batch_size, {}

    @staticmethod
    def _key(r: Run):
        return r.agent, r.seed, r.mode, tuple(sorted(r.agent_overrides.items())), tuple(sorted(r.env_overrides.items()))

    def run(self, runs: Sequence[Run]) -> list[dict]:
        todo = list({self._key(r): r for r in runs if self._key(r) not in self._done}.values())
        if todo:
            for r, tr in zip(todo, run_many(todo, max_steps=self.max_steps, batch_size=self.batch_size)):
                self._done[self._key(r)] = tr
        return [self._done[self._key(r)] for r in runs]

    def aif(self, s: int, **kw) -> Run:
        return _aif(s, **{**self.base, **kw})

    def ours(self, s: int, **kw) -> dict:
        return self.run([self.aif(s, **kw)])[0]

    def reactive(self, s: int) -> dict:
        return self.run([Run("reactive", s)])[0]


def _fig7_runs(base: Mapping[str, Any], seed: int) -> dict:
    """Figure 7's runs, per agent: the early and the late pedestrian."""
    return {name: [Run(name, seed, mode, dict(base) if name == "active_inference" else {}, ov, label)
                   for label, mode, ov in FIG7_CASES] for name in registry.AGENTS}  # fmt: skip


def _search(ep: _Episodes, seeds: Sequence[int], fig7: dict, say) -> dict:
    """The seed each figure shows: figure 4's (without the reset it collides, with it it passes; else outcomes
    differ; else the largest belief gap), figure 1's (reactive collides, ours passes), and for figures 5 and 6 the
    best of two candidates (the extreme value collides and the default passes) over the sweep's values."""
    # stage A: every seed, the runs that decide which seed each figure shows
    stage_a = [ep.aif(s) for s in seeds] + [ep.aif(s, rho_h=0.0) for s in seeds] + [ep.aif(s, b0=0.0) for s in seeds]
    stage_a += [ep.aif(s, **FIG4_ON) for s in seeds] + [ep.aif(s, **FIG4_OFF) for s in seeds]
    ep.run(stage_a + [Run("reactive", s) for s in seeds])

    def score4(s):
        on, off = ep.ours(s, **FIG4_ON), ep.ours(s, **FIG4_OFF)
        gap = float(np.mean(on["presence_belief"][: len(off["presence_belief"])]) - np.mean(off["presence_belief"]))
        return 3 * (_collided(off) and _passed(on)) + 2 * (_collided(off) and not _collided(on)) + (on["outcome"] != off["outcome"]) + 0.1 * gap

    T, react = ep.ours, ep.reactive
    s4 = _pick(seeds, score4)
    s1 = _pick(seeds, lambda s: 2 * (_collided(react(s)) and _passed(T(s))) + (_collided(react(s)) and not _collided(T(s))))
    cand = lambda extreme: sorted(seeds, key=lambda s: -(2 * _collided(T(s, **extreme)) + _passed(T(s))))[:2]
    c5, c6 = cand(dict(rho_h=0.0)), cand(dict(b0=0.0))
    stage_b = [ep.aif(s, rho_h=v) for s in c5 for v in RHO_VALUES] + [ep.aif(s, b0=v) for s in c6 for v in B0_VALUES]
    say("runs for figures 5, 6, 7")
    ep.run(stage_b + [r for rs in fig7.values() for r in rs])

    def score_sweep(key, values):
        def score(s):
            trs = [T(s, **{key: v}) for v in values]
            return 2 * _collided(trs[0]) + sum(not _collided(t) for t in trs[1:]) + 0.5 * sum(_passed(t) for t in trs[1:])
        return score

    return dict(seeds=list(seeds), s1=s1, s4=s4, c5=c5, c6=c6, s5=_pick(c5, score_sweep("rho_h", RHO_VALUES)),
                s6=_pick(c6, score_sweep("b0", B0_VALUES)))  # fmt: skip


def _draw(ep: _Episodes, chosen: dict, fig7: dict, env: EnvParams, out: Path, seed: int) -> tuple[list[Path], dict]:
    """Figures 1, 4, 5, 6 and 7 of the chosen seeds: (the files written, figures.json's record of each)."""
    s1, s4, s5, s6 = chosen["s1"], chosen["s4"], chosen["s5"], chosen["s6"]
    written: list[Path] = []
    tr_on, tr_off = ep.ours(s4, **FIG4_ON), ep.ours(s4, **FIG4_OFF)
    decisive4 = _collided(tr_off) and not _collided(tr_on)
    seeds = f"{chosen['seeds'][0]}..{chosen['seeds'][-1]}"
    note4 = "" if decisive4 else f"\n(no seed of {seeds} where the reset decides collision vs pass: the most telling one)"
    written += figures.figure_4(tr_on, tr_off, out / "figure_4",
                                f"Conditional reset, B0(z_p) = {FIG4_B0}, seed {s4} ({tr_on['mode']}): with {tr_on['outcome']}, "
                                f"without {tr_off['outcome']}{note4}")  # fmt: skip
    tr5 = [ep.ours(s5, rho_h=v) for v in RHO_VALUES]
    written += figures.figure_5(tr5, RHO_VALUES, env, out / "figure_5",
                                f"Hypothesis injection ratio, B0(z_p) = 0.8, seed {s5} ({tr5[0]['mode']})")  # fmt: skip
    tr6 = [ep.ours(s6, b0=v) for v in B0_VALUES]
    written += figures.figure_6(tr6, B0_VALUES, env, out / "figure_6",
                                f"Initial presence belief, rho_H = 0.3, seed {s6} ({tr6[0]['mode']})")  # fmt: skip
    grid = {name: ep.run(rs) for name, rs in fig7.items()}
    written += figures.figure_7(grid, [c[0] for c in FIG7_CASES], env, out / "figure_7", f"Early vs late pedestrian, seed {seed}")
    tr1r, tr1p = ep.reactive(s1), ep.ours(s1)
    decisive1 = _collided(tr1r) and not _collided(tr1p)
    note1 = "" if decisive1 else "\n(no seed where the reactive agent collides and ours does not: the most telling one)"
    written += figures.figure_1(tr1r, tr1p, env, out / "figure_1",
                                f"Reactive vs proactive, seed {s1} ({tr1p['mode']}){note1}")  # fmt: skip
    record = {
        "figure_1": {"seed": s1, "decisive": decisive1, "reactive": quote(tr1r), "active_inference": quote(tr1p)},
        "figure_4": {"seed": s4, "b0": FIG4_B0, "decisive": decisive4, "with_reset": quote(tr_on), "without_reset": quote(tr_off)},
        "figure_5": {"seed": s5, "candidates": chosen["c5"], "runs": {str(v): quote(t) for v, t in zip(RHO_VALUES, tr5)}},
        "figure_6": {"seed": s6, "candidates": chosen["c6"], "runs": {str(v): quote(t) for v, t in zip(B0_VALUES, tr6)}},
        "figure_7": {name: {c[0]: quote(t) for c, t in zip(FIG7_CASES, trs)} for name, trs in grid.items()},
    }  # fmt: skip
    return written, record


def make_all(out_dir: Path | str, seed: int = 0, *, n_search: int = SEARCH_SEEDS, max_steps: int | None = None,
             batch_size: int = 8, agent_overrides: Mapping[str, Any] | None = None, animate: bool = True,
             progress=None) -> dict:  # fmt: skip
    """Run the episodes and write figure_{1,4,5,6,7}.{png,pdf}, animation.gif (+ .mp4) and figures.json
    (seeds chosen, the searches' outcomes, numbers quoted in the notes) into ``out_dir``.

    Seeds ``seed .. seed + n_search - 1`` (mode ``random``: one of the five modes per seed) are searched;
    ``agent_overrides`` (e.g. tiny ``n_particles`` / ``n_policies`` for tests) apply to every
    active-inference run."""
    executor.enable_compilation_cache()  # a rerun (or the tests) skips the compilations
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ep = _Episodes(agent_overrides or {}, max_steps, batch_size)
    seeds = list(range(seed, seed + n_search))
    env = make_params("random", **({} if max_steps is None else {"max_steps": int(max_steps)}))
    fig7 = _fig7_runs(ep.base, seed)
    say(f"search: seeds {seeds[0]}..{seeds[-1]}")
    chosen = _search(ep, seeds, fig7, say)
    say("plotting")
    written, figs = _draw(ep, chosen, fig7, env, out, seed)
    if animate:
        say("animation")
        written += figures.animation(ep.ours(chosen["s1"]), env, out, "animation")
    search = {
        "seeds": seeds,
        **{f"{name}": {str(s): ep.ours(s, **kw)["outcome"] for s in seeds}
           for name, kw in (("default", {}), ("rho_h=0", dict(rho_h=0.0)), ("b0=0", dict(b0=0.0)),
                            (f"b0={FIG4_B0}", FIG4_ON), (f"b0={FIG4_B0},no_reset", FIG4_OFF))},
        "reactive": {str(s): ep.reactive(s)["outcome"] for s in seeds},
    }  # fmt: skip
    record = {"seed": seed, "n_search": n_search, "agent_overrides": ep.base, "max_steps": int(env.max_steps), **figs,
              "search": search, "files": sorted(p.name for p in written), "wall_s": time.perf_counter() - t0}  # fmt: skip
    aio.write_json(out / "figures.json", record)
    return record
