"""A whole evaluation run: ``evaluate(cfg, out_dir)`` runs (or resumes) one ``EvalConfig`` into a folder.

The folder (see ``store``): ``manifest.json`` first (the run's identity, refused with the differences
named when the folder holds another run), a batch file per finished batch, and ``episodes.csv``,
``summary.json``, ``table.md``, ``table.tex`` and the manifest's account of the run so far rewritten
after each batch. Rerunning the same command resumes, also after a SIGKILL: only the episodes without a
batch file run, and the files end as those of an uninterrupted run but for how it ran (the episodes'
``mean_plan_ms``, the manifest's ``execution`` times, counts and ``workers``).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from aifdrive import io as aio
from aifdrive.evaluation import executor as executor_lib
from aifdrive.evaluation import metrics, report, store
from aifdrive.evaluation.batch import DEFAULT_BATCH, BatchTask, batch_rows, plan_batches, run_batch
from aifdrive.evaluation.spec import SEED_RULE, EvalConfig, agent_world
from aifdrive.world import suite as suite_lib
from aifdrive.world.params import MODES


def params_record(agent) -> tuple[dict | None, str]:
    """(the agent's parameters as a dict when it has ``to_dict``, a digest of every parameter leaf)."""
    import jax

    leaves, treedef = jax.tree.flatten(agent.params)
    h = hashlib.sha256(str(treedef).encode())
    for leaf in leaves:
        a = np.asarray(leaf)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    to_dict = getattr(agent.params, "to_dict", None)
    return (store.jsonable(to_dict()) if callable(to_dict) else None), h.hexdigest()[:16]


def identity(cfg: EvalConfig, agent) -> dict:
    """What decides the results; a folder holds one run of exactly this. ``world``: every mode's world but for
    the mode; ``world_overrides`` only when given; ``agent_params``: the agent before an episode shows it a
    world."""
    params, digest = params_record(agent)
    spec = cfg.agent
    out = {
        "agent": spec.name,
        "agent_factory": None if spec.factory is None else f"{spec.factory.__module__}.{spec.factory.__qualname__}",
        "overrides": dict(spec.overrides),
        "modes": list(cfg.modes),
        "episodes_per_mode": cfg.episodes_per_mode,
        "seed": cfg.seed,
        "seed_rule": SEED_RULE,
        "world": {k: v for k, v in agent_world(cfg.world).to_dict().items() if k != "mode"},
        **_world_record(cfg),
    }
    # the readable dict when there is one (a digest of float leaves would differ on harmless dtype changes)
    out.update({"agent_params": params} if params is not None else {"agent_params_digest": digest})
    return store.jsonable(out)


@dataclass
class RunResult:
    out_dir: Path
    summary: dict
    rows: list
    complete: bool
    episodes_run: int  # in this call
    wall_s: float  # of this call
    manifest: dict = field(default_factory=dict)


def summary_doc(cfg: EvalConfig, rows: Sequence[Mapping], complete: bool) -> dict:
    pooled = [m for m in cfg.modes if m in MODES]
    return {
        "agent": cfg.agent.name,
        "overrides": dict(cfg.agent.overrides),
        **_world_record(cfg),
        "episodes_per_mode": cfg.episodes_per_mode,
        "seed": cfg.seed,
        "complete": complete,
        "pooled_modes": pooled,
        "definitions": metrics.DEFINITIONS,
        "by_mode": metrics.summarize_by_mode(rows, cfg.modes, pooled),
    }


def write_outputs(out_dir: Path, cfg: EvalConfig, rows: Sequence[Mapping], paper: Mapping | None, paper_src: str,
                  complete: bool) -> dict:  # fmt: skip
    """episodes.csv, summary.json, table.md, table.tex from the rows (each atomically)."""
    rows = store.sort_rows(rows, cfg.modes)
    store.write_episodes_csv(out_dir, rows)
    summary = summary_doc(cfg, rows, complete)
    if cfg.suite is not None:
        worlds = [suite_lib.episode_world(cfg.suite, cfg.split, r["seed"], r["mode"], cfg.world) for r in rows]
        aio.atomic_write_text(out_dir / "worlds.csv", _worlds_csv(rows, worlds, suite_lib.DRAWN[cfg.suite]))
        ped = [(r, w) for r, w in zip(rows, worlds) if r["mode"] in MODES]
        summary["by_field"] = {name: metrics.summarize_by_bins([r for r, _ in ped], [getattr(w, name) for _, w in ped], edges)
                               for name, edges in suite_lib.BREAKDOWN.items()}  # fmt: skip
    aio.write_json(out_dir / "summary.json", summary)
    title = _title(cfg) + ("" if complete else " (partial)")
    md, tex = report.run_table(summary["by_mode"], cfg.modes, paper, title)
    if "by_field" in summary:
        md += f"\n#### By world field (behaviour modes pooled)\n\n{report.field_table(summary['by_field'])}"
    aio.atomic_write_text(out_dir / "table.md", f"{md}\nPaper values: {paper_src}.\n")
    aio.atomic_write_text(out_dir / "table.tex", tex)
    return summary


def _worlds_csv(rows: Sequence[Mapping], worlds: Sequence, names: Sequence[str]) -> str:
    """Each episode's drawn world: mode, episode, seed and the family's drawn fields."""
    lines = [",".join(("mode", "episode", "seed", *names))]
    lines += [",".join((r["mode"], str(r["episode"]), str(r["seed"]), *(f"{getattr(w, n):.6g}" for n in names)))
              for r, w in zip(rows, worlds)]  # fmt: skip
    return "\n".join(lines) + "\n"


def _world_record(cfg: EvalConfig) -> dict:
    """``{"world_overrides": {...}}`` when the run has any, ``{"suite": ..., "split": ...}`` when its episodes draw
    their worlds from a family, else nothing (the paper's world)."""
    return {**({"world_overrides": dict(cfg.world)} if cfg.world else {}),
            **({"suite": cfg.suite, "split": cfg.split} if cfg.suite is not None else {})}  # fmt: skip


def _title(cfg: EvalConfig) -> str:
    sets = ", ".join(f"{k}={v}" for k, v in cfg.agent.overrides)
    world = ", ".join(f"{k}={v}" for k, v in cfg.world)
    suite = f", suite {cfg.suite} ({cfg.split})" if cfg.suite is not None else ""
    return (f"{cfg.agent.name}{f' ({sets})' if sets else ''}{f', world {world}' if world else ''}{suite}, "
            f"{cfg.episodes_per_mode} episodes per mode, seed {cfg.seed}")  # fmt: skip


def evaluate(cfg: EvalConfig, out_dir: Path | str, *, batch_size: int = DEFAULT_BATCH, executor=None,
             workers: int | None = None, backend: str = "local", address: str | None = None,
             progress: bool = True, max_batches: int | None = None, label: str | None = None,
             reuse_from: Path | str | None = None) -> RunResult:  # fmt: skip
    """Run (or resume) ``cfg`` into ``out_dir``. ``executor`` shares workers across runs (else one is made with
    ``workers``/``backend`` and closed); ``max_batches`` stops after that many batches (rerun to resume); a new
    ``out_dir`` takes over the finished batches of ``reuse_from``, a run of exactly this configuration. Raises
    ValueError (bad agent overrides) or store.RunMismatch."""
    from tqdm import tqdm

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1; got {batch_size}")
    out_dir, label, t_start = Path(out_dir), label or cfg.agent.name, time.perf_counter()
    cfg.agent.build(cfg.world)  # bad overrides, or a world the agent cannot drive, fail here, before anything is written
    ident = identity(cfg, cfg.agent.build())  # the agent the batches run
    paper, paper_src = _paper_reference(cfg, ident)
    with store.own(out_dir, "batches"):
        stored = store.check_identity(out_dir, ident, derived=("agent_params", "agent_params_digest", "world"))
        if stored is None and reuse_from is not None:
            stored = store.adopt_batches(out_dir, reuse_from, ident)
        wanted = {(m, i) for m in cfg.modes for i in range(cfg.n_episodes(m))}
        rows = [r for r in store.read_batches(out_dir) if (r["mode"], r["episode"]) in wanted]
        tasks = plan_batches(cfg, {(r["mode"], r["episode"]) for r in rows}, batch_size)
        prev = (stored or {}).get("execution", {})
        where = {"batch_size": batch_size, "backend": backend if executor is None else type(executor).__name__,
                 "workers": _n_workers(executor, workers, len(tasks))}  # fmt: skip
        manifest = _running_manifest(ident, prev, where, paper_src)
        store.write_manifest(out_dir, manifest)
        n_run, ex = 0, executor
        bar = tqdm(total=len(wanted), initial=len(rows), desc=label, unit="ep", disable=not progress, dynamic_ncols=True)
        bar.set_postfix(collisions=sum(int(r["collided"]) for r in rows))
        try:
            if tasks and ex is None:
                ex = executor_lib.make_executor(backend, manifest["execution"]["workers"], address)
            results = ex.map_unordered(run_batch, tasks) if tasks else iter(())
            for n_batches, (task, res) in enumerate(results, 1):
                new = batch_rows(task, res, label)
                store.write_batch(out_dir, new)  # first: from here on the batch survives a kill
                rows += new
                n_run += len(new)
                _account(manifest["execution"], task, res)
                write_outputs(out_dir, cfg, rows, paper, paper_src, complete=len(rows) == len(wanted))
                # the account so far, which a kill would otherwise take with it
                store.write_manifest(out_dir, _so_far(manifest, prev, time.perf_counter() - t_start, n_run))
                bar.update(len(new))
                bar.set_postfix(collisions=sum(int(r["collided"]) for r in rows))
                if max_batches is not None and n_batches >= max_batches:
                    break
        finally:
            bar.close()
            if ex is not None and executor is None:
                ex.close()
            wall = time.perf_counter() - t_start
            complete = len(rows) == len(wanted)
            summary = write_outputs(out_dir, cfg, rows, paper, paper_src, complete)
            manifest = _so_far(manifest, prev, wall, n_run)
            manifest["status"] = "complete" if complete else "partial"
            store.write_manifest(out_dir, manifest)
    return RunResult(out_dir, summary, store.sort_rows(rows, cfg.modes), complete, n_run, wall, manifest)


def _paper_reference(cfg: EvalConfig, ident: dict):
    """(the paper's table rows for this agent and configuration, or None; where they come from)."""
    if cfg.suite not in (None, "paper"):
        return None, f"none (suite {cfg.suite} is not the paper's world)"
    return report.paper_reference(cfg.agent.name, ident.get("agent_params"))


def _running_manifest(ident: dict, prev: Mapping, where: dict, paper_src: str) -> dict:
    """The manifest of a run under way: its identity, where it runs (``where``: batch size, backend, workers) and the
    account of the earlier calls (``prev``, their "execution") carried on."""
    return {
        "config": ident,
        "execution": {
            **where, "created": prev.get("created", now()),
            "wall_s": prev.get("wall_s", 0.0), "episodes_run": prev.get("episodes_run", 0),
            "batch_compute_s": prev.get("batch_compute_s", 0.0), "batch_episode_slots": prev.get("batch_episode_slots", 0),
            "compile_s": prev.get("compile_s", []),
            "xla": {k: prev.get("xla", {}).get(k, 0) for k in ("n_compiles", "compile_s", "cache_hits")},
            "git_revisions": sorted({*prev.get("git_revisions", []), str(aio.git_revision())}),
            **({"reused_from": prev["reused_from"]} if "reused_from" in prev else {}),
        },
        "status": "running",
        "paper_reference": paper_src,
        **aio.run_metadata(),
    }  # fmt: skip


def _so_far(manifest: dict, prev: Mapping, wall_s: float, n_run: int) -> dict:
    """``manifest`` with this call's wall time and episodes so far added to the earlier calls' (``prev``)."""
    e = {**manifest["execution"], "wall_s": round(prev.get("wall_s", 0.0) + wall_s, 3),
         "episodes_run": prev.get("episodes_run", 0) + n_run}  # fmt: skip
    e["episodes_per_s"] = round(e["episodes_run"] / e["wall_s"], 4) if e["wall_s"] > 0 else None
    return {**manifest, "execution": e}


def _account(e: dict, task: BatchTask, res: Mapping) -> None:
    """Add a finished batch's compute, padded slots and compile time to the manifest's execution record:
    ``compile_s`` one entry per compilation of the batch function (tracing included), ``xla`` every XLA
    compilation the workers made for it and how many the persistent cache served."""
    e["batch_compute_s"] = round(e["batch_compute_s"] + res["wall_s"], 3)
    e["batch_episode_slots"] += task.batch_size
    if res["compile_s"] > 0:
        e["compile_s"].append(round(res["compile_s"], 2))
    x = res.get("xla", {})  # every XLA compilation of the batch, the persistent cache's loads included
    e["xla"] = {"n_compiles": e["xla"]["n_compiles"] + x.get("n", 0),
                "compile_s": round(e["xla"]["compile_s"] + x.get("s", 0.0), 3),
                "cache_hits": e["xla"]["cache_hits"] + x.get("cache_hits", 0)}  # fmt: skip


def _n_workers(executor, workers: int | None, n_tasks: int) -> int:
    if executor is not None:
        return executor.workers
    n = executor_lib.default_workers() if workers is None else workers
    return min(n, max(1, n_tasks)) if n > 0 else 0  # no more processes than batches


def now() -> str:
    """Local time, as manifests record when a run was created."""
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")

