"""The paper's figures 1, 4, 5, 6 and 7, and an episode animation, from the project's own runs.

Two layers, kept apart:

- **running** (``Run``, ``run_many``, ``to_trace``): episodes of any agent, batched as one jitted
  ``vmap`` over (key, agent parameters, world parameters) of ``rollout.episode``, so configurations that
  differ only in parameter values (rho_H, B0, mode, activation distance) share one compilation and one
  batch; each episode comes back as a trace (dict of per-step NumPy columns, trace.csv names, plus
  ``presence_belief`` when the agent has one) cut at the episode's end;
- **plotting** (``figure_1`` ... ``figure_7``): pure functions of traces, each writing a PNG and a PDF.

``make_all(out_dir, seed)`` (``aifdrive figures``) searches a few seeds per figure for the episode that
shows the paper's point, records which it found (or that none did), and writes ``figures.json``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from aifdrive.viz.plots import draw_road  # noqa: E402
from aifdrive.world.params import MODE_NAMES, EnvParams, make_params  # noqa: E402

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

    def build(self, max_steps: int | None = None):
        from aifdrive.agents import registry

        return registry.make(self.agent, self.env(max_steps), **dict(self.agent_overrides))


_JITTED: dict = {}


def _batch_fn(agent, max_steps: int):
    """jit(vmap over (key, params, env) of one episode with its info), cached per agent code."""
    import jax

    from aifdrive.agents.base import Agent
    from aifdrive.evaluation import rollout

    key = (agent.init, agent.act, max_steps)  # reactive and rule-based share one
    if key not in _JITTED:

        def one(k, params, env):
            ep = rollout.episode(k, Agent(agent.name, params, agent.init, agent.act), env, keep_info=True, max_steps=max_steps)
            return ep.state, ep.action_mps2, ep.alive, ep.info

        _JITTED[key] = jax.jit(jax.vmap(one))
    return _JITTED[key]


def _structure(agent) -> tuple:
    import jax

    leaves, treedef = jax.tree.flatten(agent.params)
    return agent.name, agent.act, treedef, tuple(np.shape(x) for x in leaves)


def run_many(runs: Sequence[Run], *, max_steps: int | None = None, batch_size: int = 8) -> list[dict]:
    """Run every episode; returns one trace per run (same order). Runs whose agents share code and
    parameter structure go together in batches of ``batch_size`` (a short batch is padded by repeating
    its last run, so every batch has one shape and one compilation)."""
    import jax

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
    import jax

    from aifdrive.world import scenario

    if "info" not in _JITTED:
        _JITTED["info"] = jax.jit(jax.vmap(scenario.info, in_axes=(0, None)))
    return _JITTED["info"]


def to_trace(states, infos: Mapping, env: EnvParams, alive=None, actions=None, run: Run | None = None) -> dict:
    """One episode (stacked NumPy ``EnvState`` and agent info) as a trace: trace.csv columns up to the
    episode's end, ``speed_mps``, ``presence_belief`` (when the agent has one), the raw ``states`` /
    ``infos`` (cut to the same rows, for the animation) and its ``outcome``, ``mode``, ``seed``, ``label``."""
    import jax

    from aifdrive.evaluation import trace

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
    collided, passed = bool(tr["collided"][-1]), bool(tr["reached_goal"][-1])
    tr["outcome"] = trace.outcome(collided, passed)
    tr["mode"] = MODE_NAMES[int(tr["ped_mode"][0])] if tr["ped_exists"][0] else "none"
    tr["seed"] = None if run is None else run.seed
    tr["label"] = "" if run is None else run.label
    tr["t_end_s"] = float(tr["t_s"][-1])
    tr["min_distance_m"] = float(np.min(tr["distance_m"]))
    return tr


def summary(tr: Mapping) -> dict:
    """The numbers of a trace that a report quotes."""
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


# ------------------------------------------------------------------------------------------ plotting

# the paper's styles: figure 4 blue circles / orange triangles; figures 5-6 blue, light blue, green, tan
SWEEP_STYLES = (("#1f5fbf", "o"), ("#6fb6e8", "^"), ("#2ca02c", "s"), ("#c8a165", "P"))
RESET_STYLES = {"without": ("#1f5fbf", "o"), "with": ("#ff7f0e", "^")}
ZOOM_X_M = (-12.0, 28.0)  # the interaction around the truck (the paper's panels show about -5..15 m)


def save(fig, stem: Path | str, dpi: int = 130) -> list[Path]:
    """``stem.png`` and ``stem.pdf``; closes the figure."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    fig.savefig(paths[0], dpi=dpi)
    fig.savefig(paths[1])
    plt.close(fig)
    return paths


def _end_index(tr: Mapping) -> int:
    return len(tr["t_s"]) - 1


def _event_lines(ax, tr: Mapping, color, text: bool = True) -> None:
    """A dash-dot line at the collision, a dotted one at the goal (the paper's figure 4 / 5 markers)."""
    t_end = float(tr["t_s"][-1])
    if tr["outcome"] == "collided":
        ax.axvline(t_end, color=color, ls="-.", lw=1.2)
        if text:
            ax.text(t_end, 0.98, " collision", transform=ax.get_xaxis_transform(), color=color, fontsize=7, va="top")
    elif tr["outcome"] == "passed":
        ax.axvline(t_end, color=color, ls=":", lw=1.2)
        if text:
            ax.text(t_end, 0.98, " goal", transform=ax.get_xaxis_transform(), color=color, fontsize=7, va="top")


def _markevery(tr: Mapping, every_s: float = 0.5) -> int:
    dt = float(tr["t_s"][1] - tr["t_s"][0]) if len(tr["t_s"]) > 1 else 0.1
    return max(1, int(round(every_s / dt)))


def _closest(tr: Mapping) -> int:
    """Step of the collision, else of the closest approach (where the pedestrian is drawn)."""
    hit = np.flatnonzero(np.asarray(tr["collided"]) > 0)
    return int(hit[0]) if hit.size else int(np.argmin(tr["distance_m"]))


def _top_down(ax, traces: Sequence[Mapping], styles, labels, env: EnvParams, x_range=ZOOM_X_M, ped: bool = True) -> None:
    """Ego centre paths, each pedestrian's lateral path (dotted, same colour) and its position at the
    collision / closest approach (filled dot), collisions marked with a red x."""
    draw_road(ax, env, x_range)
    for tr, (color, marker), label in zip(traces, styles, labels):
        ax.plot(tr["ego_x_m"], tr["ego_y_m"], color=color, lw=1.8, marker=marker, ms=3.5, markevery=_markevery(tr),
                label=f"{label} ({tr['outcome']})")  # fmt: skip
        exists = np.asarray(tr["ped_exists"]) > 0
        if ped and exists.any():
            i = _closest(tr)
            ax.plot(tr["ped_x_m"][exists], tr["ped_y_m"][exists], ls=":", color=color, lw=1.2)
            ax.plot(tr["ped_x_m"][i], tr["ped_y_m"][i], "o", mfc="#e0312f", mec=color, mew=1.5, ms=7)
            ax.plot(tr["ego_x_m"][i], tr["ego_y_m"][i], marker=marker, color=color, ms=7, mfc="white", mew=1.5)
        if tr["outcome"] == "collided":
            i = _closest(tr)
            ax.plot(tr["ped_x_m"][i], tr["ped_y_m"][i], "x", color="red", ms=12, mew=3, zorder=10)
    ax.set_ylim(env.occ_cy_m - env.occ_width_m / 2 - 0.5, env.road_left_edge_y_m + 0.5)
    ax.set_xlabel("x position [m]")
    ax.set_ylabel("y position [m]")


def figure_4(with_reset: Mapping, without_reset: Mapping, stem: Path | str, title: str = "") -> list[Path]:
    """Conditional reset: (a) B_t(z_p) and (b) speed over time, with (orange) and without (blue)."""
    fig, (ax_b, ax_v) = plt.subplots(1, 2, figsize=(10, 3.8))
    for tr, key, label in ((without_reset, "without", "without conditional reset"), (with_reset, "with", "with conditional reset")):
        color, marker = RESET_STYLES[key]
        me = _markevery(tr)
        lab = f"{label} ({tr['outcome']})"
        ax_b.plot(tr["t_s"], tr["presence_belief"], "--", color=color, marker=marker, ms=4, markevery=me, label=lab)
        ax_v.plot(tr["t_s"], tr["speed_mps"], "--", color=color, marker=marker, ms=4, markevery=me, label=lab)
        seen = np.flatnonzero(np.asarray(tr["ped_visible"]) > 0)
        for ax in (ax_b, ax_v):
            _event_lines(ax, tr, color)
            if seen.size:
                ax.axvline(tr["t_s"][seen[0]], color=color, lw=0.8, alpha=0.5)
    ax_b.set_ylim(-0.03, 1.03)
    ax_b.set_ylabel("presence belief $B_t(z_p)$")
    ax_v.set_ylabel("speed [m/s]")
    ax_b.set_title("(a) belief in the pedestrian's existence", fontsize=9)
    ax_v.set_title("(b) speed", fontsize=9)
    for ax in (ax_b, ax_v):
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    ax_b.legend(fontsize=7, loc="lower left")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save(fig, stem)


def sweep_figure(traces: Sequence[Mapping], labels: Sequence[str], env: EnvParams, stem: Path | str,
                 title: str = "") -> list[Path]:  # fmt: skip
    """Figures 5 and 6: (a) top-down trajectories and (b) speed over time, one curve per parameter value."""
    fig = plt.figure(figsize=(10, 7.2))
    ax_t = fig.add_subplot(2, 1, 1)
    styles = SWEEP_STYLES[: len(traces)]
    _top_down(ax_t, traces, styles, labels, env)
    ax_t.set_title("(a) trajectories (ego centre; pedestrian dotted, drawn at the collision / closest approach)", fontsize=9)
    ax_t.legend(fontsize=7, loc="lower right", ncol=2)
    ax_v = fig.add_subplot(2, 1, 2)
    for tr, (color, marker), label in zip(traces, styles, labels):
        ax_v.plot(tr["t_s"], tr["speed_mps"], color=color, marker=marker, ms=4, markevery=_markevery(tr), label=label)
        _event_lines(ax_v, tr, color)
    ax_v.set_xlabel("time [s]")
    ax_v.set_ylabel("speed [m/s]")
    ax_v.set_title("(b) speed profile", fontsize=9)
    ax_v.grid(alpha=0.3)
    ax_v.legend(fontsize=7, loc="lower right", ncol=len(traces))
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save(fig, stem)


def figure_5(traces: Sequence[Mapping], rho_values: Sequence[float], env: EnvParams, stem, title: str = "") -> list[Path]:
    return sweep_figure(traces, [rf"$\rho_H$={v:g}" for v in rho_values], env, stem, title)


def figure_6(traces: Sequence[Mapping], b0_values: Sequence[float], env: EnvParams, stem, title: str = "") -> list[Path]:
    return sweep_figure(traces, [rf"$B_0(z_p)$={v:g}" for v in b0_values], env, stem, title)


AGENT_TITLES = {"reactive": "Reactive", "rule_based": "Rule-based", "ppo_lstm": "PPO-LSTM", "active_inference": "Ours (active inference)"}
EARLY_LATE_STYLES = (("#e8b10e", "o"), ("#1f5fbf", "^"))  # the paper: yellow early, blue late


def figure_7(grid: Mapping[str, Sequence[Mapping]], case_labels: Sequence[str], env: EnvParams, stem,
             title: str = "") -> list[Path]:  # fmt: skip
    """2 x 2: per agent, the trajectories for an early- and a late-appearing pedestrian."""
    fig, axes = plt.subplots(2, 2, figsize=(12, 5.6), sharex=True, sharey=True)
    for ax, (name, traces) in zip(axes.ravel(), grid.items()):
        _top_down(ax, traces, EARLY_LATE_STYLES, case_labels, env)
        ax.set_title(AGENT_TITLES.get(name, name), fontsize=10)
        ax.legend(fontsize=6.5, loc="lower right")
    for ax in axes[0]:
        ax.set_xlabel("")
    for ax in axes[:, 1]:
        ax.set_ylabel("")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save(fig, stem)


def figure_1(reactive: Mapping, proactive: Mapping, env: EnvParams, stem, title: str = "") -> list[Path]:
    """(a) reactive, (b) proactive in the same episode: ego positions every 0.5 s coloured by speed."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.4), sharex=True)
    vmax = max(float(np.max(reactive["speed_mps"])), float(np.max(proactive["speed_mps"])))
    sc = None
    for ax, tr, name in ((axes[0], reactive, "(a) reactive"), (axes[1], proactive, "(b) proactive (active inference)")):
        _top_down(ax, [tr], [("0.3", "")], ["ego"], env)
        me = _markevery(tr)
        sc = ax.scatter(tr["ego_x_m"][::me], tr["ego_y_m"][::me], c=tr["speed_mps"][::me], cmap="viridis", vmin=0.0,
                        vmax=vmax, s=28, zorder=6, edgecolors="k", linewidths=0.4)  # fmt: skip
        v_min = float(np.min(tr["speed_mps"]))
        ax.set_title(f"{name}: {tr['outcome']} at t = {tr['t_end_s']:.1f} s, minimum speed {v_min:.1f} m/s, "
                     f"closest approach {tr['min_distance_m']:.2f} m", fontsize=9)  # fmt: skip
        ax.legend(fontsize=7, loc="lower right")
    axes[0].set_xlabel("")
    fig.colorbar(sc, ax=list(axes), label="ego speed [m/s] (dots every 0.5 s)", shrink=0.85)
    fig.suptitle(title, fontsize=9)
    return save(fig, stem)


def animation(tr: Mapping, env: EnvParams, out_dir: Path | str, name: str = "animation") -> list[Path]:
    """GIF (and MP4 where imageio-ffmpeg is installed) of one active-inference episode, drawn by
    ``single.frames``: particles coloured by weight (hidden vs visible), the truck's shadow, the plan and
    the B_t(z_p) gauge."""
    from aifdrive.evaluation import single
    from aifdrive.world import render

    n = len(tr["t_s"])
    rec = single.EpisodeRecord(states=tr["states"], actions_mps2=tr["actions_mps2"], infos=tr["infos"],
                               plan_ms=np.zeros(n), compile_s=0.0)  # fmt: skip
    if tr.get("mode") in MODE_NAMES:  # the caption names the mode drawn, not "random"
        env = env.replace(mode=tr["mode"])
    frames = single.frames(rec, env)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [render.write_animation(out_dir / f"{name}.gif", frames, fps=1.0 / float(env.dt_s))]
    if render.has_mp4_support():
        paths.append(render.write_animation(out_dir / f"{name}.mp4", frames, fps=1.0 / float(env.dt_s)))
    return paths


# ------------------------------------------------------------------------------------------ make_all

RHO_VALUES = (0.0, 0.1, 0.3, 0.8)  # figure 5
B0_VALUES = (0.0, 0.2, 0.4, 1.0)  # figure 6
FIG4_B0 = 0.4  # the paper's figure 4a starts near 0.4
FIG7_AGENTS = ("reactive", "rule_based", "ppo_lstm", "active_inference")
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


def _pick(seeds: Sequence[int], score) -> tuple[int, float]:
    """The first seed with the highest score."""
    scores = [score(s) for s in seeds]
    best = int(np.argmax(scores))
    return seeds[best], float(scores[best])


def make_all(out_dir: Path | str, seed: int = 0, *, n_search: int = SEARCH_SEEDS, max_steps: int | None = None,
             batch_size: int = 8, agent_overrides: Mapping[str, Any] | None = None, animate: bool = True,
             progress=None) -> dict:  # fmt: skip
    """Run the episodes and write figure_{1,4,5,6,7}.{png,pdf}, animation.gif (+ .mp4) and figures.json
    (seeds chosen, the searches' outcomes, numbers quoted in the notes) into ``out_dir``.

    Seeds ``seed .. seed + n_search - 1`` (mode ``random``: one of the five modes per seed) are searched;
    ``agent_overrides`` (e.g. tiny ``n_particles`` / ``n_policies`` for tests) apply to every
    active-inference run."""
    from aifdrive.evaluation import executor

    executor.enable_compilation_cache()  # a rerun (or the tests) skips the compilations
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = dict(agent_overrides or {})
    seeds = list(range(seed, seed + n_search))
    env = make_params("random", **({} if max_steps is None else {"max_steps": int(max_steps)}))
    cache: dict = {}

    def run(runs: Sequence[Run]) -> list[dict]:
        key = lambda r: (r.agent, r.seed, r.mode, tuple(sorted(r.agent_overrides.items())), tuple(sorted(r.env_overrides.items())))
        todo = list({key(r): r for r in runs if key(r) not in cache}.values())
        if todo:
            for r, tr in zip(todo, run_many(todo, max_steps=max_steps, batch_size=batch_size)):
                cache[key(r)] = tr
        return [cache[key(r)] for r in runs]

    def aif(s, **kw):
        return _aif(s, **{**base, **kw})

    # stage A: every seed, the runs that decide which seed each figure shows
    say(f"search: seeds {seeds[0]}..{seeds[-1]}")
    on4 = dict(b0=FIG4_B0)
    off4 = dict(b0=FIG4_B0, use_conditional_reset=False)
    stage_a = [aif(s) for s in seeds] + [aif(s, rho_h=0.0) for s in seeds] + [aif(s, b0=0.0) for s in seeds]
    stage_a += [aif(s, **on4) for s in seeds] + [aif(s, **off4) for s in seeds]
    stage_a += [Run("reactive", s) for s in seeds]
    run(stage_a)
    T = lambda s, **kw: run([aif(s, **kw)])[0]
    react = lambda s: run([Run("reactive", s)])[0]

    # figure 4: without the reset it collides, with it it passes (else: outcomes differ, else the largest belief gap)
    def score4(s):
        on, off = T(s, **on4), T(s, **off4)
        gap = float(np.mean(on["presence_belief"][: len(off["presence_belief"])]) - np.mean(off["presence_belief"]))
        return 3 * (_collided(off) and _passed(on)) + 2 * (_collided(off) and not _collided(on)) + (on["outcome"] != off["outcome"]) + 0.1 * gap

    s4, sc4 = _pick(seeds, score4)
    # figure 1: reactive collides, active inference passes
    s1, sc1 = _pick(seeds, lambda s: 2 * (_collided(react(s)) and _passed(T(s))) + (_collided(react(s)) and not _collided(T(s))))
    # figures 5 / 6: the extreme value (0) collides and the default passes; the two best candidates get the middle values
    cand = lambda extreme: sorted(seeds, key=lambda s: -(2 * _collided(T(s, **extreme)) + _passed(T(s))))[:2]
    c5, c6 = cand(dict(rho_h=0.0)), cand(dict(b0=0.0))
    stage_b = [aif(s, rho_h=v) for s in c5 for v in RHO_VALUES] + [aif(s, b0=v) for s in c6 for v in B0_VALUES]
    fig7_runs = {name: [Run(name, seed, mode, dict(base) if name == "active_inference" else {}, ov, label)
                        for label, mode, ov in FIG7_CASES] for name in FIG7_AGENTS}  # fmt: skip
    say("runs for figures 5, 6, 7")
    run(stage_b + [r for rs in fig7_runs.values() for r in rs])

    def score_sweep(key, values):
        def score(s):
            trs = [T(s, **{key: v}) for v in values]
            return 2 * _collided(trs[0]) + sum(not _collided(t) for t in trs[1:]) + 0.5 * sum(_passed(t) for t in trs[1:])
        return score

    s5, sc5 = _pick(c5, score_sweep("rho_h", RHO_VALUES))
    s6, sc6 = _pick(c6, score_sweep("b0", B0_VALUES))

    say("plotting")
    written: list[Path] = []
    tr_on, tr_off = T(s4, **on4), T(s4, **off4)
    decisive4 = _collided(tr_off) and not _collided(tr_on)
    note4 = "" if decisive4 else f"\n(no seed of {seeds[0]}..{seeds[-1]} where the reset decides collision vs pass: the most telling one)"
    written += figure_4(tr_on, tr_off, out / "figure_4",
                        f"Conditional reset, B0(z_p) = {FIG4_B0}, seed {s4} ({tr_on['mode']}): with {tr_on['outcome']}, "
                        f"without {tr_off['outcome']}{note4}")  # fmt: skip
    tr5 = [T(s5, rho_h=v) for v in RHO_VALUES]
    written += figure_5(tr5, RHO_VALUES, env, out / "figure_5",
                        f"Hypothesis injection ratio, B0(z_p) = 0.8, seed {s5} ({tr5[0]['mode']})")  # fmt: skip
    tr6 = [T(s6, b0=v) for v in B0_VALUES]
    written += figure_6(tr6, B0_VALUES, env, out / "figure_6",
                        f"Initial presence belief, rho_H = 0.3, seed {s6} ({tr6[0]['mode']})")  # fmt: skip
    grid = {name: run(rs) for name, rs in fig7_runs.items()}
    written += figure_7(grid, [c[0] for c in FIG7_CASES], env, out / "figure_7", f"Early vs late pedestrian, seed {seed}")
    tr1r, tr1p = react(s1), T(s1)
    decisive1 = _collided(tr1r) and not _collided(tr1p)
    note1 = "" if decisive1 else "\n(no seed where the reactive agent collides and ours does not: the most telling one)"
    written += figure_1(tr1r, tr1p, env, out / "figure_1",
                        f"Reactive vs proactive, seed {s1} ({tr1p['mode']}){note1}")  # fmt: skip
    if animate:
        say("animation")
        written += animation(tr1p, env, out, "animation")

    search = {
        "seeds": seeds,
        **{f"{name}": {str(s): T(s, **kw)["outcome"] for s in seeds}
           for name, kw in (("default", {}), ("rho_h=0", dict(rho_h=0.0)), ("b0=0", dict(b0=0.0)),
                            (f"b0={FIG4_B0}", on4), (f"b0={FIG4_B0},no_reset", off4))},
        "reactive": {str(s): react(s)["outcome"] for s in seeds},
    }  # fmt: skip
    record = {
        "seed": seed, "n_search": n_search, "agent_overrides": base, "max_steps": int(env.max_steps),
        "figure_1": {"seed": s1, "decisive": decisive1, "reactive": summary(tr1r), "active_inference": summary(tr1p)},
        "figure_4": {"seed": s4, "b0": FIG4_B0, "decisive": decisive4, "with_reset": summary(tr_on), "without_reset": summary(tr_off)},
        "figure_5": {"seed": s5, "candidates": c5, "runs": {str(v): summary(t) for v, t in zip(RHO_VALUES, tr5)}},
        "figure_6": {"seed": s6, "candidates": c6, "runs": {str(v): summary(t) for v, t in zip(B0_VALUES, tr6)}},
        "figure_7": {name: {c[0]: summary(t) for c, t in zip(FIG7_CASES, trs)} for name, trs in grid.items()},
        "search": search,
        "files": sorted(p.name for p in written),
        "wall_s": time.perf_counter() - t0,
    }  # fmt: skip
    (out / "figures.json").write_text(json.dumps(record, indent=2, default=float) + "\n")
    return record
