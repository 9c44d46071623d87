"""The paper's experiments as sets of ``evaluate`` runs: ``ablate`` (the rho_H x B0 grid and Conditional
Reset off) and ``reproduce`` (the baselines and the ablation, ending in REPRODUCTION.md).

Every configuration is one run folder (``run.evaluate``), so a sweep resumes where it stopped and meets
the same episodes in every row (``spec``'s seed rule). One executor serves all runs of a sweep.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from aifdrive import io as aio
from aifdrive.agents.registry import AGENTS
from aifdrive.evaluation import executor as executor_lib
from aifdrive.evaluation import report, store
from aifdrive.evaluation.batch import DEFAULT_BATCH
from aifdrive.evaluation.run import RunResult, evaluate, now
from aifdrive.evaluation.spec import AgentSpec, EvalConfig, world_items
from aifdrive.world.params import MODES

# ---- the paper's ablation grid ------------------------------------------------------------------

RHO_SWEEP = (0.0, 0.1, 0.3, 0.8)  # at B0 = 0.8
B0_SWEEP = (0.0, 0.2, 0.4, 0.8)  # at rho_H = 0.3
DEFAULT_RHO, DEFAULT_B0 = 0.3, 0.8
SWEPT = ("rho_h", "b0", "use_conditional_reset")  # what the ablation varies: not an --set override


def ablation_label(rho_h: float, b0: float, reset: bool = True) -> str:
    return f"rho_h={rho_h:g}_b0={b0:g}" + ("" if reset else "_no_reset")


def ablation_rows() -> list[report.AblationRow]:
    """(group, run label, rho_H, B0, conditional reset) in the paper's row order, then reset off."""
    rows = [("rho", ablation_label(r, DEFAULT_B0), r, DEFAULT_B0, True) for r in RHO_SWEEP]
    rows += [("b0", ablation_label(DEFAULT_RHO, b), DEFAULT_RHO, b, True) for b in B0_SWEEP]
    rows.append(("reset", ablation_label(DEFAULT_RHO, DEFAULT_B0, False), DEFAULT_RHO, DEFAULT_B0, False))
    return rows


def ablation_configs(extra: Mapping[str, Any] | None = None) -> dict[str, dict]:
    """{run label: active-inference overrides}, each configuration once (the paper's shared row too)."""
    out = {}
    for _, label, rho, b0, reset in ablation_rows():
        ov = {**(extra or {}), "rho_h": rho, "b0": b0}
        if not reset:
            ov["use_conditional_reset"] = False
        out.setdefault(label, ov)
    return out


# ---- running a sweep ----------------------------------------------------------------------------


@dataclass
class SweepResult:
    out_dir: Path
    summaries: dict  # run label -> summary["by_mode"]
    runs: dict  # run label -> RunResult
    wall_s: float


def _check_extra(extra: Mapping[str, Any] | None) -> None:
    clash = sorted(set(extra or {}) & set(SWEPT))
    if clash:
        raise ValueError(f"--set {clash[0]} is what this experiment varies; leave it out")


def run_all(cfgs: Mapping[str, EvalConfig], out_dir: Path, batch_size, executor, workers, backend, address, progress,
            reuse_from: Path | None = None):  # fmt: skip
    """Every configuration as an ``evaluate`` run in ``out_dir/<label>``; with ``reuse_from``, a new run takes over
    the batches of ``reuse_from/<label>`` when that folder holds the same configuration."""
    own = executor is None
    ex = executor or executor_lib.make_executor(backend, workers, address)
    try:
        return {label: evaluate(cfg, out_dir / label, batch_size=batch_size, executor=ex, progress=progress, label=label,
                                reuse_from=None if reuse_from is None else Path(reuse_from) / label)
                for label, cfg in cfgs.items()}  # fmt: skip
    finally:
        if own:
            ex.close()


def check_points_inputs(agents: Sequence[str], episodes_per_mode: int) -> None:
    """ValueError naming the first bad input of a sweep of points (``robustness``, ``frontier``): no or
    an unknown agent in ``--agents``, an ``--episodes-per-mode`` below 1; before anything is written."""
    if not agents:
        raise ValueError(f"--agents is empty; agents are {', '.join(AGENTS)}")
    for a in agents:
        if a not in AGENTS:
            raise ValueError(f"unknown agent {a!r} in --agents; agents are {', '.join(AGENTS)}")
    if isinstance(episodes_per_mode, bool) or not isinstance(episodes_per_mode, int) or episodes_per_mode < 1:
        raise ValueError(f"--episodes-per-mode must be an integer >= 1; got {episodes_per_mode!r}")


def run_points(out_dir: Path, top: Mapping, cfgs: Mapping[str, EvalConfig], write: Callable, *, batch_size, workers,
               backend, address, progress):  # fmt: skip
    """A sweep of ``evaluate`` points (``robustness``, ``frontier``) under ``out_dir``'s lock, held to the end:
    the top manifest (a rerun with another ``top`` is refused), every point, then ``write(rows, complete)``
    (each keyed by point label) for the sweep's tables. Returns (what ``write`` returns, runs, wall s)."""
    with store.own(out_dir):
        stored = store.check_identity(out_dir, top)
        manifest = {"config": top, "created": (stored or {}).get("created", now()), **aio.run_metadata()}
        store.write_manifest(out_dir, manifest)
        t0 = time.perf_counter()
        runs = run_all(cfgs, out_dir, batch_size, None, workers, backend, address, progress)
        doc = write({k: r.rows for k, r in runs.items()}, {k: r.complete for k, r in runs.items()})
        wall_s = time.perf_counter() - t0
        store.write_manifest(out_dir, {**manifest, "totals": execution_record(runs, wall_s)})
        return doc, runs, wall_s


def _ablation_evals(episodes_per_mode, seed, modes, extra, world, factory, suite=None, split="train") -> dict[str, EvalConfig]:
    """{run label: EvalConfig} of the ablation, every configuration's agent built (so valid) before any runs."""
    _check_extra(extra)
    world = world_items(world)
    cfgs = {label: EvalConfig(AgentSpec.of("active_inference", ov, factory), tuple(modes), episodes_per_mode,
                              seed, world, suite, split)
            for label, ov in ablation_configs(extra).items()}  # fmt: skip
    for cfg in cfgs.values():
        cfg.agent.build(cfg.world)
    return cfgs


def ablate(out_dir: Path | str, *, episodes_per_mode: int = 120, seed: int = 0, modes: Sequence[str] = MODES,
           extra: Mapping[str, Any] | None = None, world: Mapping[str, Any] | None = None,
           batch_size: int = DEFAULT_BATCH, workers: int | None = None, backend: str = "local",
           address: str | None = None, progress: bool = True, executor=None,
           factory: Callable | None = None, reuse_from: Path | str | None = None, suite: str | None = None,
           split: str = "train") -> SweepResult:  # fmt: skip
    """Every ablation configuration as an ``evaluate`` run in ``out_dir/<label>`` (each with the world
    overrides ``world``, and with ``suite`` each episode in a world drawn from it), then the ablation tables
    (pooled and per mode) beside the paper's in ``out_dir/ablation.md`` / ``.tex``. ``reuse_from``: a folder of
    runs by label (a frontier run's ``active_inference``): a configuration it already ran is taken from it
    (``run.evaluate``)."""
    out_dir = Path(out_dir)
    cfgs = _ablation_evals(episodes_per_mode, seed, modes, extra, world, factory, suite, split)
    t0 = time.perf_counter()
    with store.own(out_dir):  # the tables' folder: one sweep at a time, nothing half-written left
        runs = run_all(cfgs, out_dir, batch_size, executor, workers, backend, address, progress, reuse_from)
        summaries = {k: r.summary["by_mode"] for k, r in runs.items()}
        report.write_ablation_tables(out_dir, ablation_rows(), summaries, modes)
    return SweepResult(out_dir, summaries, runs, time.perf_counter() - t0)


def reproduce(out_dir: Path | str, *, episodes_per_mode: int = 120, seed: int = 0,
              agents: Sequence[str] = tuple(AGENTS), extra: Mapping[str, Any] | None = None,
              world: Mapping[str, Any] | None = None, batch_size: int = DEFAULT_BATCH, workers: int | None = None,
              backend: str = "local", address: str | None = None, progress: bool = True,
              factory: Callable | None = None, frontier_md: str | None = None,
              reuse_from: Path | str | None = None, suite: str | None = None, split: str = "train") -> Path:  # fmt: skip
    """The baseline table (``agents``), the ablation tables and the per-mode tables, ending in
    ``out_dir/REPRODUCTION.md``. ``extra`` overrides go to every active-inference configuration, the world
    overrides ``world`` to every run; "ours" in the baseline table is the ablation's rho_H = 0.3, B0 = 0.8
    run (run once). ``frontier_md``: a frontier run's dominance statement (``frontier.comparison_md``), for
    REPRODUCTION.md. ``reuse_from``: as ``ablate``'s (the ablation rows a frontier run already ran are not
    run again). ``suite``, ``split``: every run's episodes draw their worlds from that family. Rerun to resume."""
    world = world_items(world)  # refused naming the parameter, before anything is written
    _ablation_evals(episodes_per_mode, seed, MODES, extra, world, factory, suite, split)  # so is every ablation row
    unknown = [a for a in agents if a not in AGENTS]
    if unknown:
        raise ValueError(f"unknown agent {unknown[0]!r}; agents are {', '.join(AGENTS)}")
    out_dir = Path(out_dir)
    others = {a: EvalConfig(AgentSpec.of(a, None, factory), MODES, episodes_per_mode, seed, world, suite, split)
              for a in agents if a != "active_inference"}  # fmt: skip
    for cfg in others.values():
        cfg.agent.build(cfg.world)  # an agent that cannot be built fails now, not after hours of ablation
    top = store.jsonable({"episodes_per_mode": episodes_per_mode, "seed": seed, "agents": list(agents),
                          "extra": dict(extra or {}),
                          **({"world_overrides": dict(world)} if world else {}),
                          **({"suite": suite, "split": split} if suite is not None else {})})  # fmt: skip
    with store.own(out_dir):  # held to the end: REPRODUCTION.md and the tables are written here too
        stored = store.check_identity(out_dir, top)
        store.write_manifest(out_dir, {"config": top, "created": (stored or {}).get("created", now()), **aio.run_metadata()})
        t0 = time.perf_counter()
        ex = executor_lib.make_executor(backend, workers, address)
        try:
            abl = ablate(out_dir / "ablation", episodes_per_mode=episodes_per_mode, seed=seed, extra=extra, world=world,
                         batch_size=batch_size, progress=progress, executor=ex, factory=factory,
                         reuse_from=reuse_from, suite=suite, split=split)  # fmt: skip
            base_runs = run_all(others, out_dir / "baseline", batch_size, ex, None, backend, address, progress)
        finally:
            ex.close()
        wall = time.perf_counter() - t0
        baseline = {a: r.summary["by_mode"] for a, r in base_runs.items()}
        if "active_inference" in agents:
            baseline["active_inference"] = abl.summaries[ablation_label(DEFAULT_RHO, DEFAULT_B0)]
        runs = {f"baseline/{a}": r for a, r in base_runs.items()} | {f"ablation/{k}": r for k, r in abl.runs.items()}
        text = report.reproduction_md(baseline, abl.summaries, ablation_rows(), runs, wall_s=wall,
                                      totals=throughput(runs), estimate_s=estimate_full_s(runs, 120, ex.workers),
                                      episodes_per_mode=episodes_per_mode, extra=dict(extra or {}), world=dict(world),
                                      workers=ex.workers, frontier_md=frontier_md)  # fmt: skip
        aio.atomic_write_text(out_dir / "REPRODUCTION.md", text)
        report.write_baseline_tables(out_dir, baseline)
        manifest = {"config": top, "created": (stored or {}).get("created", now()), **aio.run_metadata()}
        store.write_manifest(out_dir, {**manifest, "totals": execution_record(runs, wall)})
        return out_dir / "REPRODUCTION.md"


# ---- how long it took, and would take ------------------------------------------------------------


def throughput(runs: Mapping[str, RunResult]) -> dict:
    """Totals over the runs' manifests (every invocation that contributed): wall seconds, episodes, the
    batch function's compilations and their seconds, every XLA compilation, and the batch compute per padded
    episode slot."""
    ex = [r.manifest["execution"] for r in runs.values()]
    slots = sum(e["batch_episode_slots"] for e in ex)
    return {
        "wall_s": sum(e["wall_s"] for e in ex),
        "episodes": sum(e["episodes_run"] for e in ex),
        "compile_s": sum(sum(e["compile_s"]) for e in ex),
        "n_compiles": sum(len(e["compile_s"]) for e in ex),
        # every XLA compilation, small ones and the persistent cache's loads included (absent in older manifests)
        "xla_compiles": sum(e.get("xla", {}).get("n_compiles", 0) for e in ex),
        "xla_compile_s": round(sum(e.get("xla", {}).get("compile_s", 0.0) for e in ex), 3),
        "xla_cache_hits": sum(e.get("xla", {}).get("cache_hits", 0) for e in ex),
        "compute_s_per_episode": (sum(e["batch_compute_s"] for e in ex) / slots) if slots else math.nan,
    }


def execution_record(runs: Mapping[str, RunResult], wall_s: float) -> dict:
    """A sweep's account for its top manifest: its points, this call's wall time, and ``throughput``'s totals
    (compilations of the batch function and of XLA in all) over every point."""
    return {"points": len(runs), "wall_s_this_call": round(wall_s, 3), **throughput(runs)}


def estimate_full_s(runs: Mapping[str, RunResult], episodes_per_mode: int, workers: int) -> float:
    """Wall time of the same runs at ``episodes_per_mode``: batch compute per episode slot (as measured),
    spread over the workers, plus each run's measured compile time once per worker in parallel."""
    t = throughput(runs)
    n_eps = sum(len(r.summary["by_mode"]) - 1 for r in runs.values()) * episodes_per_mode  # modes per run
    w = max(1, workers)  # workers compile in parallel, so compile time spreads over them too
    return (n_eps * t["compute_s_per_episode"] + t["compile_s"]) / w
