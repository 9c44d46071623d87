"""Robustness to sensor faults: each agent under each fault (``world.sensor``) at three levels, one fault
at a time, beside the fault-free world, as a set of ``evaluate`` runs ending in ``robustness.md`` /
``.json`` / ``.csv`` (the figure, ``robustness.png``, is ``viz.robustness``'s).

Every point (agent, fault, level) is one run folder, ``OUT/<agent>/<fault>_<level>`` (``fault_free``
for the clean world), run with the fault as a world override (``EvalConfig.world``, the ``-p`` of
``evaluate``), so it resumes where it stopped and every point meets the same pedestrians (the seed rule).
The agents are left as they are: our agent's sensor model (``agents.belief.SENSOR_FIELDS``) is what it
brings to a faulty sensor. Beside it, ``active_inference_told`` is our agent told the fault: the sensor
model's matching fields set to the fault's values (``told_overrides``). The ``automotive`` fault combines
three faults at once. The tables are rebuilt from the run folders' episodes.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, NamedTuple, Sequence

import numpy as np

from aifdrive import io as aio
from aifdrive.agents.registry import AGENTS, LABELS
from aifdrive.evaluation import metrics, report, store
from aifdrive.evaluation.batch import DEFAULT_BATCH
from aifdrive.evaluation.spec import AgentSpec, EvalConfig
from aifdrive.evaluation.sweeps import check_points_inputs, run_points
from aifdrive.world import suite as suite_lib
from aifdrive.world.params import MODES, make_params


class Fault(NamedTuple):
    param: str  # the world parameter (EnvParams field); a combined fault: its parameters joined by "+"
    levels: tuple[float, ...]  # in ``unit``
    unit: str
    label: str
    combo: tuple[tuple[str, float], ...] = ()  # a combined fault: its world overrides (one level, 1)


FAULTS = {
    "noise": Fault("meas_noise_std_m", (0.1, 0.3, 0.5), "m", "measurement noise std"),
    "miss": Fault("detect_miss_prob", (0.1, 0.3, 0.5), "per step", "missed-detection probability"),
    "latency": Fault("obs_latency_steps", (0.1, 0.2, 0.3), "s", "detection latency"),
    "phantom": Fault("phantom_rate_per_step", (0.01, 0.05, 0.1), "per step", "phantom-detection rate"),
    "automotive": Fault("meas_noise_std_m+detect_miss_prob+phantom_rate_per_step", (1.0,), "on",
                        "automotive sensor: noise 0.3 m, miss 0.1, phantoms 0.1 per step",
                        (("detect_miss_prob", 0.1), ("meas_noise_std_m", 0.3), ("phantom_rate_per_step", 0.1))),
}
FAULT_FREE = "fault_free"
TOLD = "active_inference_told"  # our agent told the fault (``told_overrides``)
TOLD_LABEL = "Ours (told)"

DEFINITIONS = """Per point, over every episode of its modes pooled:
- CR: share of runs with a collision; timeouts: share of runs that neither collided nor reached the goal.
- TTG (time to goal): mean over runs without a collision, a timed-out run counted at the step limit
  (max_steps * dt_s = {cap:g} s); so it rises both when an agent is slower and when it stalls.
- PT: mean time to the goal over the runs that reached it (as evaluate's PT).
Each as mean ± standard error (ddof = 1). Level 0 is the fault-free world (the same run for every fault).
Latency levels are seconds of whole steps: obs_latency_steps = level / dt_s. The automotive sensor is three
faults at once (level 1). "Ours (told)" is our agent with its sensor model set to the fault (noise ->
meas_std_m, miss -> p_detect = 1 - miss, latency -> latency_s, phantoms -> clutter_rate_per_step); "Ours"
keeps its default sensor model."""


def world_value(fault: str, level: float):
    """The world parameter's value of a fault level (latency: seconds -> whole steps at the world's dt)."""
    f = FAULTS[fault]
    if f.param != "obs_latency_steps":
        return level
    dt = make_params().dt_s
    steps = round(level / dt)
    if not math.isclose(steps * dt, level, abs_tol=1e-9):
        raise ValueError(f"latency {level} s is not a whole number of steps of dt_s = {dt} s")
    return steps


def world_of(fault: str, level: float) -> dict:
    """The world overrides of a fault level."""
    f = FAULTS[fault]
    return dict(f.combo) if f.combo else {f.param: world_value(fault, level)}


def told_overrides(world: Mapping[str, float]) -> dict:
    """Our agent's sensor model told a fault's world overrides: noise -> ``meas_std_m``, a miss probability
    -> ``p_detect`` = 1 - it, latency -> ``latency_s``, phantoms -> ``clutter_rate_per_step``."""
    dt = make_params().dt_s
    told = {"meas_noise_std_m": ("meas_std_m", lambda v: v), "detect_miss_prob": ("p_detect", lambda v: 1.0 - v),
            "obs_latency_steps": ("latency_s", lambda v: v * dt), "phantom_rate_per_step": ("clutter_rate_per_step", lambda v: v)}  # fmt: skip
    return {told[k][0]: float(told[k][1](v)) for k, v in world.items()}


def point_label(fault: str | None, level: float | None = None) -> str:
    return FAULT_FREE if fault is None else f"{fault}_{level:g}"


def points(faults: Sequence[str]) -> list[tuple[str | None, float, dict]]:
    """(fault or None, level, world overrides) of every point of one agent: the fault-free world first."""
    out = [(None, 0.0, {})]
    for name in faults:
        out += [(name, lv, world_of(name, lv)) for lv in FAULTS[name].levels]
    return out


def point_agents(top: Mapping) -> list[str]:
    """The table's rows: the agents, and ours told the fault (``TOLD``) where the sweep has it."""
    return [*top["agents"], *([TOLD] if top.get("told") else [])]


def point_items(top: Mapping, agent: str):
    """(fault or None, level, world) of one row's points: ``TOLD`` has no fault-free point (ours is it)."""
    pts = points(list(top["faults"]))
    return pts[1:] if agent == TOLD else pts


def check_inputs(agents: Sequence[str], faults: Sequence[str], episodes_per_mode: int) -> None:
    """ValueError naming the first bad input, before anything is written."""
    check_points_inputs(agents, episodes_per_mode)
    if not faults:
        raise ValueError(f"--faults is empty; faults are {', '.join(FAULTS)}")
    for f in faults:
        if f not in FAULTS:
            raise ValueError(f"unknown fault {f!r} in --faults; faults are {', '.join(FAULTS)}")


def point_metrics(rows: Sequence[Mapping], cap_s: float) -> dict:
    """CR, timeouts, TTG, PT (``DEFINITIONS``) of a point's episodes (episodes.csv rows): the counts, CR
    and PT of ``metrics.summarize``, with the timeout rate and the time to goal beside them."""
    s = metrics.summarize(rows)
    collided = metrics.column(rows, "collided") > 0.5
    reached = (metrics.column(rows, "passed") > 0.5) & ~collided  # as summarize: a collision is no pass
    ttg = np.where(reached, metrics.column(rows, "pass_time_s"), cap_s)[~collided]
    return {
        **{k: s[k] for k in ("n_episodes", "n_collided", "n_timed_out", "n_reached_goal", "collision_rate")},
        "timeout_rate": metrics.mean_se((~collided & ~reached).astype(float)),
        "time_to_goal_s": metrics.mean_se(ttg), "pass_time_s": s["pass_time_s"],
    }  # fmt: skip


@dataclass
class RobustnessResult:
    out_dir: Path
    doc: dict  # robustness.json
    runs: dict  # "<agent>/<point>" -> RunResult
    wall_s: float


def robustness(out_dir: Path | str, *, agents: Sequence[str] = tuple(AGENTS), faults: Sequence[str] = tuple(FAULTS),
               episodes_per_mode: int = 40, seed: int = 0, modes: Sequence[str] = MODES,
               batch_size: int = DEFAULT_BATCH, workers: int | None = None, backend: str = "local",
               address: str | None = None, progress: bool = True, told: bool = True, suite: str | None = None,
               split: str = "train") -> RobustnessResult:  # fmt: skip
    """Every (agent, point) as an ``evaluate`` run in ``out_dir/<agent>/<point>``, then the tables; with
    ``told`` (and our agent among ``agents``) also ours told each fault (``TOLD``); with ``suite``, each
    episode in a world drawn from that family (``split``). Raises ValueError on bad input before anything is
    written; rerun to resume."""
    check_inputs(agents, faults, episodes_per_mode)
    agents, faults = tuple(dict.fromkeys(agents)), tuple(dict.fromkeys(faults))
    out_dir = Path(out_dir)
    cfgs = {f"{a}/{point_label(f, lv)}": EvalConfig(AgentSpec.of(a), tuple(modes), episodes_per_mode, seed, world,
                                                    suite, split)
            for a in agents for f, lv, world in points(faults)}  # fmt: skip
    if told and "active_inference" in agents:
        cfgs.update({f"{TOLD}/{point_label(f, lv)}": EvalConfig(AgentSpec.of("active_inference", told_overrides(world)),
                                                                tuple(modes), episodes_per_mode, seed, world, suite, split)
                     for f, lv, world in points(faults)[1:]})  # fmt: skip
    for cfg in cfgs.values():
        cfg.agent.build(cfg.world)  # an agent that cannot be built fails now, not hours in
    top = store.jsonable({"experiment": "robustness", "agents": list(agents), "faults": {f: FAULTS[f]._asdict() for f in faults},
                          "told": told and "active_inference" in agents, "modes": list(modes),
                          "episodes_per_mode": episodes_per_mode, "seed": seed,
                          **({"suite": suite, "split": split} if suite is not None else {})})  # fmt: skip
    doc, runs, wall_s = run_points(out_dir, top, cfgs, lambda rows, complete: write_tables(out_dir, top, rows, complete),
                                   batch_size=batch_size, workers=workers, backend=backend, address=address,
                                   progress=progress)  # fmt: skip
    return RobustnessResult(out_dir, doc, runs, wall_s)


def collect(top: Mapping, rows: Mapping[str, Sequence[Mapping]], complete: Mapping[str, bool]) -> dict:
    """robustness.json: the configuration, the definitions and a record per (agent, fault, level)."""
    p = make_params()
    cap_s = p.max_steps * p.dt_s
    out = []
    for agent in point_agents(top):
        for fault, level, world in point_items(top, agent):
            key = f"{agent}/{point_label(fault, level)}"
            out.append({"agent": agent, "fault": fault or FAULT_FREE, "level": level,
                        "unit": FAULTS[fault].unit if fault else "", "world": world, "run_dir": key,
                        "complete": bool(complete[key]), **point_metrics(rows[key], cap_s)})  # fmt: skip
    return {**top, "time_limit_s": cap_s, "definitions": DEFINITIONS.format(cap=cap_s), "points": out}


# a sweep point's metrics (``point_metrics``): as table columns, and as CSV columns (mean, then its SE)
MD_METRICS = (("collision_rate", "CR ↓"), ("timeout_rate", "timeouts ↓"), ("time_to_goal_s", "TTG [s] ↓"),
              ("pass_time_s", "PT [s] ↓"))  # fmt: skip
METRIC_COLUMNS = ("n_episodes", "n_collided", "n_timed_out", "n_reached_goal",
                  *(c for m, _ in MD_METRICS for c in (m, f"{m}_se")))  # fmt: skip
CSV_COLUMNS = ("agent", "fault", "level", "unit", "run_dir", "complete", *METRIC_COLUMNS)


def points_csv(points: Sequence[Mapping], columns: Sequence[str], extra=lambda pt: {}) -> str:
    """CSV text of sweep points, one row each: ``columns`` of the point (``extra(pt)`` adds or replaces
    fields), each metric of ``MD_METRICS`` as its mean and standard error; None as an empty cell."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for pt in points:
        flat = {**pt, **extra(pt)}
        for m, _ in MD_METRICS:
            v = pt[m] or {}
            flat[m], flat[f"{m}_se"] = v.get("mean"), v.get("se")
        w.writerow(["" if flat[c] is None else flat[c] for c in columns])
    return buf.getvalue()


def write_outputs(out_dir: Path, name: str, doc: Mapping, csv_text: str, md_text: str) -> Mapping:
    """NAME.json, NAME.csv, NAME.md of a sweep in ``out_dir``, each written atomically; returns ``doc``."""
    aio.write_json(out_dir / f"{name}.json", doc)
    aio.atomic_write_text(out_dir / f"{name}.csv", csv_text)
    aio.atomic_write_text(out_dir / f"{name}.md", md_text)
    return doc


def markdown(doc: Mapping) -> str:
    """robustness.md: a table per fault, rows agent x level (level 0: the fault-free run)."""
    free = {pt["agent"]: pt for pt in doc["points"] if pt["fault"] == FAULT_FREE}
    partial = not all(pt["complete"] for pt in doc["points"])
    lines = [f"## Robustness to sensor faults{' (partial)' if partial else ''}", "",
             f"Agents {', '.join(doc['agents'])}; {doc['episodes_per_mode']} episodes per mode of "
             f"{', '.join(doc['modes'])}, seed {doc['seed']}{suite_lib.describe(doc)}; one fault at a time.", ""]  # fmt: skip
    for name, f in doc["faults"].items():
        lines += [f"### {f['label']} ({name}: `{f['param']}`, {f['unit']})", "",
                  f"| Agent | level [{f['unit']}] | n | {' | '.join(h for _, h in MD_METRICS)} |",
                  f"|{'---|' * (3 + len(MD_METRICS))}"]  # fmt: skip
        for agent in point_agents(doc):
            pts = [free[agent]] if agent in free else []
            pts += [pt for pt in doc["points"] if pt["agent"] == agent and pt["fault"] == name]
            for pt in pts:
                cells = [report.cell(pt[m], None, with_paper=False) for m, _ in MD_METRICS]
                lines.append(f"| {label(agent)} | {pt['level']:g} | {pt['n_episodes']} | {' | '.join(cells)} |")
        lines.append("")
    lines += [doc["definitions"], "", "Run folders: `<agent>/<point>` beside this file (each an `aifdrive evaluate` run).", ""]
    return "\n".join(lines)


def label(agent: str) -> str:
    """A row's label: the agent's, or ``TOLD_LABEL``."""
    return TOLD_LABEL if agent == TOLD else LABELS.get(agent, agent)


def write_tables(out_dir: Path, top: Mapping, rows: Mapping[str, Sequence[Mapping]], complete: Mapping[str, bool]) -> dict:
    """robustness.json, .csv, .md from the runs' episodes (each written atomically)."""
    doc = store.jsonable(collect(top, rows, complete))
    return write_outputs(out_dir, "robustness", doc, points_csv(doc["points"], CSV_COLUMNS), markdown(doc))
