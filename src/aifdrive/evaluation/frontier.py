"""The safety-efficiency frontier: each agent swept over its own risk knob, as a set of ``evaluate`` runs
ending in ``frontier.md`` / ``.json`` / ``.csv`` (the figure, ``frontier.png``, is ``viz.frontier``'s).

Every point is one run folder, ``OUT/<agent>/<knob=value>``, with the same modes, episodes and seed, so
every point meets the same pedestrians (the seed rule) and a rerun resumes where it stopped. The tables
are rebuilt from the run folders' episodes, with ``robustness.point_metrics`` (CR, timeouts, time to
goal, PT). Whether active inference dominates every baseline point is ``dominance``, a pure function.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

from aifdrive.agents.ppo_lstm import DEFAULT_CHECKPOINT_DIR, checkpoint_path, collision_knob, portable_dir
from aifdrive.agents.registry import AGENTS, LABELS
from aifdrive.evaluation import report, store
from aifdrive.evaluation.batch import DEFAULT_BATCH
from aifdrive.evaluation.robustness import MD_METRICS, METRIC_COLUMNS, point_metrics, points_csv, write_outputs
from aifdrive.evaluation.spec import AgentSpec, EvalConfig, world_items
from aifdrive.evaluation.sweeps import ablation_configs, check_points_inputs, run_points
from aifdrive.world import suite as suite_lib
from aifdrive.world.params import MODES, make_params

# Each agent's risk knob. Active inference: the paper's 7 ablation points (rho_H at B0 = 0.8, B0 at
# rho_H = 0.3), plus rho_H 0 and 0.8 at B0 0.4, the corners the two one-at-a-time sweeps leave out,
# and the agent's desired speed at the default rho_H and B0 (the shipped 12 m/s is the default point), the
# efficiency knob a user turns first: does a faster drive reach the fast baselines' points?
# Rule-based: its zone speed over the 3..11 m/s (the shipped 5 and the paper's ~9 among them).
# Reactive: its soft collision margin, around the shared default of 1 m.
AIF_EXTRA = ((0.0, 0.4), (0.8, 0.4))
DESIRED_SPEEDS_MPS = (10.0, 14.0, 16.0, 20.0)
ZONE_SPEEDS_MPS = (3.0, 5.0, 7.0, 9.0, 11.0)
SAFETY_MARGINS_M = (0.5, 1.0, 2.0, 3.0)
TTG_TOL_S = 0.1  # the dominance statement's slack in time to goal
_EPS = 1e-9  # float round-off: a point exactly at a bound (0.09 + 0.01 vs 0.1) is within it

DEFINITIONS = """Per point, over every episode of its modes pooled (as `aifdrive robustness`):
- CR: share of runs with a collision; timeouts: share of runs that neither collided nor reached the goal.
- TTG (time to goal, the efficiency axis): mean over the runs without a collision, a timed-out run counted
  at the step limit ({cap:g} s), so that waiting forever is not free; a collided run has no time to goal
  (it is counted in CR instead).
- PT: mean time to the goal over the runs that reached it.
Each as mean ± standard error (ddof = 1). A point is on its agent's Pareto front when no other point of
that agent has both a lower-or-equal CR and TTG, one of them strictly lower. A baseline point is
dominated when some active-inference point has CR <= the baseline's CR + its standard error and
TTG <= the baseline's TTG + {tol:g} s."""


class Point(NamedTuple):
    agent: str
    label: str  # the run folder under OUT/<agent>/
    knobs: dict  # what this point sets, e.g. {"zone_speed_mps": 5.0}
    overrides: dict  # the agent overrides (evaluate's --set)


# PPO-LSTM's points: the shipped policy and the committed policies trained on the same reward at other
# collision_log_prob (``aifdrive train-ppo --collision-log-prob``), one folder each.
PPO_KNOBS_DIR = DEFAULT_CHECKPOINT_DIR.parent / "ppo_lstm_knobs"


def shipped_ppo_checkpoints() -> tuple[Path, ...]:
    """The shipped policy's folder, then the committed knob policies' folders (sorted by name)."""
    return (DEFAULT_CHECKPOINT_DIR, *sorted(d for d in PPO_KNOBS_DIR.iterdir() if d.is_dir()))


def default_grid(agent: str, ppo_checkpoints: Sequence[str | Path] = ()) -> list[Point]:
    """The points of one agent (``ppo_checkpoints``: PPO-LSTM's policies, default
    ``shipped_ppo_checkpoints``)."""
    if agent == "active_inference":
        cfgs = ablation_configs()  # the ablation's rows, minus the reset-off one: not a risk knob
        cfgs = {k: v for k, v in cfgs.items() if v.get("use_conditional_reset", True)}
        cfgs.update({f"rho_h={r:g}_b0={b:g}": {"rho_h": r, "b0": b} for r, b in AIF_EXTRA})
        cfgs.update({f"desired_speed_mps={v:g}": {"desired_speed_mps": v} for v in DESIRED_SPEEDS_MPS})
        return [Point(agent, k, dict(v), dict(v)) for k, v in cfgs.items()]
    if agent == "rule_based":
        return [Point(agent, f"zone_speed_mps={v:g}", {"zone_speed_mps": v}, {"zone_speed_mps": v}) for v in ZONE_SPEEDS_MPS]
    if agent == "reactive":
        return [Point(agent, f"safety_margin_m={v:g}", {"safety_margin_m": v}, {"safety_margin_m": v}) for v in SAFETY_MARGINS_M]
    if agent == "ppo_lstm":
        return ppo_points(ppo_checkpoints or shipped_ppo_checkpoints())
    raise ValueError(f"unknown agent {agent!r} in --agents; agents are {', '.join(AGENTS)}")


def ppo_points(checkpoints: Sequence[str | Path]) -> list[Point]:
    """A point per checkpoint folder, labelled by the collision knob its config.json records (a
    repeated value gets the folder's name appended). ValueError naming a folder without config.json."""
    out, seen = [], set()
    for d in checkpoints:
        d = checkpoint_path(d).resolve()
        cfg_path = d / "config.json"
        if not cfg_path.is_file():
            raise ValueError(f"--ppo-checkpoints: {d} has no config.json (a folder `aifdrive train-ppo` wrote)")
        knob, value = collision_knob(json.loads(cfg_path.read_text())["reward"])
        label = f"{knob}={value:g}"
        label = f"{label}_{d.name}" if label in seen else label
        seen.add(label)
        where = portable_dir(d)
        out.append(Point("ppo_lstm", label, {knob: value, "checkpoint_dir": where}, {"checkpoint_dir": where}))
    return out


# ---- the Pareto front and the dominance statement (pure, on point records) ----------------------


def _val(pt: Mapping, metric: str) -> float:
    v = pt.get(metric)
    return math.inf if v is None else v["mean"]


def _se(pt: Mapping, metric: str) -> float:
    v = pt.get(metric)
    return 0.0 if v is None or v["se"] is None else v["se"]


def pareto_front(points: Sequence[Mapping]) -> list[Mapping]:
    """The points no other point beats: lower-or-equal CR and TTG (``collision_rate``, ``time_to_goal_s``
    mean_se dicts), one strictly lower. Equal points all stay. Sorted by TTG, then CR; a point without a
    TTG (every run collided) is never on it."""
    pts = [p for p in points if p.get("time_to_goal_s") is not None]
    key = lambda p: (_val(p, "collision_rate"), _val(p, "time_to_goal_s"))
    front = [p for p in pts
             if not any(key(q)[0] <= key(p)[0] and key(q)[1] <= key(p)[1] and key(q) != key(p) for q in pts)]  # fmt: skip
    return sorted(front, key=lambda p: (key(p)[1], key(p)[0]))


def dominates(ours: Mapping, base: Mapping, ttg_tol_s: float = TTG_TOL_S) -> bool:
    """CR(ours) <= CR(base) + SE(CR(base)) and TTG(ours) <= TTG(base) + ttg_tol_s (no TTG: never)."""
    if ours.get("time_to_goal_s") is None or ours.get("collision_rate") is None:
        return False
    cr_ok = _val(ours, "collision_rate") <= _val(base, "collision_rate") + _se(base, "collision_rate") + _EPS
    return cr_ok and _val(ours, "time_to_goal_s") <= _val(base, "time_to_goal_s") + ttg_tol_s + _EPS


def dominance(points: Sequence[Mapping], ours: str = "active_inference", ttg_tol_s: float = TTG_TOL_S) -> list[dict]:
    """For every baseline point (``agent`` != ``ours``): the labels of the ``ours`` points that dominate it."""
    mine = [p for p in points if p["agent"] == ours]
    return [{"agent": b["agent"], "label": b["label"],
             "dominated_by": [p["label"] for p in mine if dominates(p, b, ttg_tol_s)]}
            for b in points if b["agent"] != ours]  # fmt: skip


def comparison_md(doc: Mapping) -> str:
    """The dominance statement of a frontier.json document, as markdown (frontier.md, REPRODUCTION.md)."""
    if "active_inference" not in doc["agents"]:
        return "No active-inference points: no dominance statement.\n"
    rows = doc["dominance"]
    n_dom = sum(bool(r["dominated_by"]) for r in rows)
    pts = {(p["agent"], p["label"]): p for p in doc["points"]}
    lines = [f"{n_dom} of {len(rows)} baseline points are dominated by an active-inference point (CR within one "
             f"standard error of the baseline's, time to goal within {doc['ttg_tol_s']:g} s).", "",
             "| Baseline | point | CR | TTG [s] | dominated by |", "|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        p = pts[(r["agent"], r["label"])]
        by = ", ".join(r["dominated_by"]) or "**none**"
        lines.append(f"| {LABELS.get(r['agent'], r['agent'])} | {r['label']} | {report.cell(p['collision_rate'], None, with_paper=False)} "
                     f"| {report.cell(p['time_to_goal_s'], None, with_paper=False)} | {by} |")  # fmt: skip
    return "\n".join(lines) + "\n"


# ---- running it ---------------------------------------------------------------------------------


@dataclass
class FrontierResult:
    out_dir: Path
    doc: dict  # frontier.json
    runs: dict  # "<agent>/<label>" -> RunResult
    wall_s: float


def frontier(out_dir: Path | str, *, agents: Sequence[str] = tuple(AGENTS), episodes_per_mode: int = 120,
             seed: int = 0, modes: Sequence[str] = MODES, ppo_checkpoints: Sequence[str | Path] = (),
             grid: Mapping[str, Sequence[Point]] | None = None, world: Mapping[str, Any] | None = None,
             batch_size: int = DEFAULT_BATCH,
             workers: int | None = None, backend: str = "local", address: str | None = None,
             progress: bool = True, suite: str | None = None, split: str = "train") -> FrontierResult:  # fmt: skip
    """Every point of ``agents`` as an ``evaluate`` run in ``out_dir/<agent>/<label>``, then the tables.
    ``grid`` replaces an agent's points (``default_grid`` otherwise); ``world``: world overrides of every
    point (``-p``); ``suite``: each episode in a world drawn from that family (``split``). Raises ValueError on
    bad input before anything is written; rerun to resume."""
    check_points_inputs(agents, episodes_per_mode)
    world = world_items(world)
    agents = tuple(dict.fromkeys(agents))
    grid = {a: list((grid or {}).get(a) or default_grid(a, ppo_checkpoints)) for a in agents}
    out_dir = Path(out_dir)
    cfgs = {f"{p.agent}/{p.label}": EvalConfig(AgentSpec.of(p.agent, p.overrides), tuple(modes), episodes_per_mode, seed,
                                               world, suite, split)
            for pts in grid.values() for p in pts}  # fmt: skip
    for cfg in cfgs.values():
        cfg.agent.build(cfg.world)  # a bad point fails now, not an hour in
    top = store.jsonable({"experiment": "frontier", "agents": list(agents), "modes": list(modes),
                          "episodes_per_mode": episodes_per_mode, "seed": seed,
                          "points": {a: [p._asdict() for p in pts] for a, pts in grid.items()},
                          **({"world_overrides": dict(world)} if world else {}),
                          **({"suite": suite, "split": split} if suite is not None else {})})  # fmt: skip
    doc, runs, wall_s = run_points(out_dir, top, cfgs, lambda rows, complete: write_tables(out_dir, top, rows, complete),
                                   batch_size=batch_size, workers=workers, backend=backend, address=address,
                                   progress=progress)  # fmt: skip
    return FrontierResult(out_dir, doc, runs, wall_s)


def collect(top: Mapping, rows: Mapping[str, Sequence[Mapping]], complete: Mapping[str, bool]) -> dict:
    """frontier.json: the configuration, definitions, a record per point, each agent's front, dominance."""
    p = make_params()
    cap_s = p.max_steps * p.dt_s
    pts = [{"agent": a, "label": pt["label"], "knobs": pt["knobs"], "run_dir": f"{a}/{pt['label']}",
            "complete": bool(complete[f"{a}/{pt['label']}"]), **point_metrics(rows[f"{a}/{pt['label']}"], cap_s)}
           for a in top["agents"] for pt in top["points"][a]]  # fmt: skip
    fronts = {a: [q["label"] for q in pareto_front([q for q in pts if q["agent"] == a])] for a in top["agents"]}
    return {**top, "time_limit_s": cap_s, "ttg_tol_s": TTG_TOL_S,
            "definitions": DEFINITIONS.format(cap=cap_s, tol=TTG_TOL_S), "points": pts, "fronts": fronts,
            "dominance": dominance(pts) if "active_inference" in top["agents"] else []}  # fmt: skip


CSV_COLUMNS = ("agent", "label", "knobs", "run_dir", "complete", "on_front", *METRIC_COLUMNS)


def _csv(doc: Mapping) -> str:
    return points_csv(doc["points"], CSV_COLUMNS, lambda pt: {"knobs": json.dumps(pt["knobs"], sort_keys=True),
                                                             "on_front": pt["label"] in doc["fronts"][pt["agent"]]})


def markdown(doc: Mapping) -> str:
    """frontier.md: a table of every point (front points marked), then the dominance statement."""
    partial = not all(pt["complete"] for pt in doc["points"])
    lines = [f"## Safety-efficiency frontier{' (partial)' if partial else ''}", "",
             f"Agents {', '.join(doc['agents'])}; {doc['episodes_per_mode']} episodes per mode of "
             f"{', '.join(doc['modes'])}, seed {doc['seed']}{suite_lib.describe(doc)}; the same episodes at every point.", "",
             f"| Agent | point | front | n | {' | '.join(h for _, h in MD_METRICS)} |",
             f"|{'---|' * (4 + len(MD_METRICS))}"]  # fmt: skip
    for pt in doc["points"]:
        cells = [report.cell(pt[m], None, with_paper=False) for m, _ in MD_METRICS]
        front = "•" if pt["label"] in doc["fronts"][pt["agent"]] else ""
        lines.append(f"| {LABELS.get(pt['agent'], pt['agent'])} | {pt['label']} | {front} | {pt['n_episodes']} | {' | '.join(cells)} |")
    lines += ["", "### Dominance", "", comparison_md(doc), doc["definitions"], "",
              "Run folders: `<agent>/<point>` beside this file (each an `aifdrive evaluate` run).", ""]  # fmt: skip
    return "\n".join(lines)


def write_tables(out_dir: Path, top: Mapping, rows: Mapping[str, Sequence[Mapping]], complete: Mapping[str, bool]) -> dict:
    """frontier.json, .csv, .md from the runs' episodes (each written atomically)."""
    doc = store.jsonable(collect(top, rows, complete))
    return write_outputs(out_dir, "frontier", doc, _csv(doc), markdown(doc))


def read(out_dir: Path | str) -> dict:
    """A frontier run's frontier.json; ValueError naming the folder when it has none."""
    path = Path(out_dir) / "frontier.json"
    if not path.is_file():
        raise ValueError(f"--frontier: {out_dir} has no frontier.json (a folder `aifdrive frontier` wrote)")
    return json.loads(path.read_text())
