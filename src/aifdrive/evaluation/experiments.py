"""The paper's experiments: ``evaluate`` (one agent configuration, N episodes per mode), ``ablate``
(the rho_H x B0 grid and Conditional Reset off) and ``reproduce`` (baselines + ablation + REPRODUCTION.md).

Seeds. Episode i of mode m in a run with seed S uses the integer seed ``episode_seed(S, m, i)`` (a hash
of the three; ``aifdrive run --mode m --seed <it>`` replays it) and the key ``PRNGKey(seed)``, split as
``rollout.episode`` does. Nothing else enters: the outcome does not depend on the batch an episode ran
in, the worker, or the order. Every agent and every ablation configuration meets the same pedestrians
(common random numbers), which sharpens comparisons between rows.

Batches. A batch is one jitted ``lax.map`` of ``rollout.outcome`` (an episode as a ``while_loop`` that
stops when it ends) over a fixed batch size (a short last batch is padded, so each worker compiles once
per configuration). The agent sees the
world parameters of mode ``random`` (its model never knows the mode), so one compiled function serves
every mode: the world parameters are an argument, not a constant.

Store. See ``store``: a batch file per finished batch, merged outputs rewritten after each batch, resume
by rerunning the same command, refusal (naming the differences) of other arguments in the same folder.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import numpy as np

from aifdrive import io as aio
from aifdrive.evaluation import executor as executor_lib
from aifdrive.evaluation import metrics, report, store, trace
from aifdrive.world.params import MODE_NAMES, MODES, NONE, make_params

DEFAULT_BATCH = 8
SEED_RULE = "blake2b('S/mode/i')[:4] & 0x7fffffff"


# ---- what is run ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class AgentSpec:
    """An agent by name and overrides, rebuilt in each worker. ``factory(name, env, **overrides)``
    defaults to ``agents.registry.make``; tests pass their own (a module-level function)."""

    name: str
    overrides: tuple[tuple[str, Any], ...] = ()
    factory: Callable | None = None

    @classmethod
    def of(cls, name: str, overrides: Mapping[str, Any] | None = None, factory: Callable | None = None) -> "AgentSpec":
        return cls(name, tuple(sorted((overrides or {}).items())), factory)

    def build(self):
        """The agent, with the world of mode ``random`` as its model (it never knows the mode)."""
        if self.factory is None:
            from aifdrive.agents import registry

            return registry.make(self.name, agent_world(), **dict(self.overrides))
        return self.factory(self.name, agent_world(), **dict(self.overrides))


def agent_world():
    return make_params("random")


@dataclass(frozen=True)
class EvalConfig:
    agent: AgentSpec
    modes: tuple[str, ...] = MODES
    episodes_per_mode: int = 120
    seed: int = 0

    def __post_init__(self):
        if self.episodes_per_mode < 1:
            raise ValueError(f"episodes_per_mode must be >= 1; got {self.episodes_per_mode}")
        if not 0 <= self.seed < 2**31:
            raise ValueError(f"seed must be in [0, 2^31); got {self.seed}")
        if not self.modes:
            raise ValueError("modes must name at least one mode")
        bad = [m for m in self.modes if m not in MODE_NAMES]
        if bad:
            raise ValueError(f"unknown mode {bad[0]!r}; modes are {', '.join(MODE_NAMES)} (or all)")


def parse_modes(text: str) -> tuple[str, ...]:
    """``"all"`` -> the five behaviour modes; ``"hesitant,none"`` -> those (order kept, repeats dropped)."""
    out: list[str] = []
    for tok in (t.strip() for t in text.split(",")):
        for m in MODES if tok == "all" else (tok,):
            if m not in MODE_NAMES:
                raise ValueError(f"unknown mode {m!r} in --modes; use all or a list of {', '.join(MODE_NAMES)}")
            if m not in out:
                out.append(m)
    if not out:
        raise ValueError("--modes is empty")
    return tuple(out)


def parse_value(text: str) -> Any:
    """``"8"`` -> 8, ``"0.3"`` -> 0.3, ``"false"`` -> False; anything else stays text."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_set(items: Sequence[str] | None) -> dict:
    """``["rho_h=0.1", "use_conditional_reset=false"]`` -> ``{"rho_h": 0.1, "use_conditional_reset": False}``."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set must look like KEY=VALUE; got {item!r}")
        out[key.strip()] = parse_value(value)
    return out


def episode_seed(seed: int, mode: str, episode: int) -> int:
    """The integer seed of episode ``episode`` of ``mode`` in a run with ``seed`` (see the module doc)."""
    digest = hashlib.blake2b(f"{seed}/{mode}/{episode}".encode(), digest_size=8).digest()
    return int.from_bytes(digest[:4], "big") & 0x7FFFFFFF


# ---- one batch, in a worker --------------------------------------------------------------------


class BatchTask(NamedTuple):
    agent: AgentSpec
    mode: str
    episodes: tuple[int, ...]
    seeds: tuple[int, ...]
    batch_size: int  # padded to this


_AGENTS: dict = {}  # per worker process: AgentSpec -> agent
_COMPILED: dict = {}  # per worker process: code + parameter structure + batch size -> executable


def _batch_outcomes(init, act, name, max_steps, keys, params, env):
    import jax
    import jax.numpy as jnp

    from aifdrive.agents.base import Agent
    from aifdrive.evaluation import rollout

    agent = Agent(name, params, init, act)

    def one(key):
        out = rollout.outcome(key, agent, env, max_steps=max_steps)
        ped = rollout.initial_state(key, env).ped
        out["ped_mode"] = jnp.where(ped.exists, ped.mode, NONE)
        return out

    # one episode after another (lax.map), not a vmap: each stops when it ends, and on the CPU a vmapped
    # planner step costs about twice as much per episode (measured: 11.6 vs 5.7 ms at M = N = 100)
    return jax.lax.map(one, keys)


def _keys(seeds: Sequence[int]):
    import jax

    return jax.vmap(jax.random.PRNGKey)(np.asarray(seeds, dtype=np.int32))


def _signature(tree) -> tuple:
    """Structure, shapes and dtypes of a pytree: what a compiled function is specialised on."""
    import jax

    leaves, treedef = jax.tree.flatten(tree)
    return treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x).__name__))) for x in leaves)


def _compiled(spec: AgentSpec, batch_size: int, env) -> tuple[Any, Any, float]:
    """(agent, compiled batch function (keys, env) -> outcomes, compile seconds: 0 when already compiled
    in this process). The agent's parameters are compile-time constants (folding them saves about a fifth
    of a planning step on the CPU, against one compile per configuration and worker); the world's are an
    argument, so one executable serves every mode."""
    import jax

    agent = _AGENTS.get(spec) or _AGENTS.setdefault(spec, spec.build())
    key = (spec, _signature(env), int(env.max_steps), batch_size)
    if key in _COMPILED:
        return agent, _COMPILED[key], 0.0
    fn = jax.jit(lambda keys, world: _batch_outcomes(agent.init, agent.act, agent.name, int(env.max_steps),
                                                     keys, agent.params, world))  # fmt: skip
    t0 = time.perf_counter()
    _COMPILED[key] = fn.lower(_keys([0] * batch_size), env).compile()
    return agent, _COMPILED[key], time.perf_counter() - t0


def run_batch(task: BatchTask) -> dict:
    """Outcomes of a batch: {"outcomes": {metric: (n,) array}, "wall_s", "compile_s", "mean_plan_ms"}.
    ``mean_plan_ms`` = wall time of the batch / the steps its episodes ran (padding included): one agent
    step of one episode (world step and metrics included)."""
    import jax

    env = make_params(task.mode)
    agent, compiled, compile_s = _compiled(task.agent, task.batch_size, env)
    n = len(task.seeds)
    seeds = list(task.seeds) + [task.seeds[-1]] * (task.batch_size - n)  # padding: discarded below
    keys = _keys(seeds)
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(keys, env))
    wall_s = time.perf_counter() - t0
    return {
        "outcomes": {k: np.asarray(v)[:n] for k, v in out.items()},
        "wall_s": wall_s,
        "compile_s": compile_s,
        "mean_plan_ms": wall_s * 1e3 / max(int(np.sum(out["n_steps"])), 1),
    }


def batch_rows(task: BatchTask, result: Mapping, label: str) -> list[dict]:
    """episodes.csv rows of a finished batch, in their on-disk form."""
    o = result["outcomes"]
    rows = []
    for j, (ep, seed) in enumerate(zip(task.episodes, task.seeds)):
        rows.append({
            "agent": label, "mode": task.mode, "episode": ep, "seed": seed,
            "collided": bool(o["collided"][j]), "passed": bool(o["passed"][j]), "timed_out": bool(o["timed_out"][j]),
            "pass_time_s": o["pass_time_s"][j], "min_distance_m": o["min_distance_m"][j],
            "min_ttc_s": o["min_ttc_s"][j], "n_steps": int(o["n_steps"][j]), "ped_mode": MODE_NAMES[int(o["ped_mode"][j])],
            "mean_plan_ms": round(float(result["mean_plan_ms"]), 4), "batch_size": task.batch_size,
        })  # fmt: skip
    return store.canonical(rows)


def plan_batches(cfg: EvalConfig, done: set, batch_size: int) -> list[BatchTask]:
    """The episodes not yet done, mode by mode, in batches of at most ``batch_size``."""
    tasks = []
    for mode in cfg.modes:
        todo = [i for i in range(cfg.episodes_per_mode) if (mode, i) not in done]
        for s in range(0, len(todo), batch_size):
            eps = tuple(todo[s : s + batch_size])
            tasks.append(BatchTask(cfg.agent, mode, eps, tuple(episode_seed(cfg.seed, mode, i) for i in eps), batch_size))
    return tasks


# ---- a whole run ---------------------------------------------------------------------------------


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
    """What decides the results; a folder holds one run of exactly this."""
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
        "world": {k: v for k, v in agent_world().to_dict().items() if k != "mode"},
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
        "episodes_per_mode": cfg.episodes_per_mode,
        "seed": cfg.seed,
        "complete": complete,
        "pooled_modes": pooled,
        "definitions": metrics.__doc__.split("\n\n", 1)[1].strip(),
        "by_mode": metrics.summarize_by_mode(rows, cfg.modes, pooled),
    }


def write_outputs(out_dir: Path, cfg: EvalConfig, rows: Sequence[Mapping], paper: Mapping | None, paper_src: str,
                  complete: bool) -> dict:  # fmt: skip
    """episodes.csv, summary.json, table.md, table.tex from the rows (each atomically)."""
    rows = store.sort_rows(rows, cfg.modes)
    store.write_episodes_csv(out_dir, rows)
    summary = summary_doc(cfg, rows, complete)
    trace.write_config_json(out_dir / "summary.json", summary)
    title = _title(cfg) + ("" if complete else " (partial)")
    md, tex = report.run_table(summary["by_mode"], cfg.modes, paper, title)
    aio.atomic_write_text(out_dir / "table.md", f"{md}\nPaper values: {paper_src}.\n")
    aio.atomic_write_text(out_dir / "table.tex", tex)
    return summary


def _title(cfg: EvalConfig) -> str:
    sets = ", ".join(f"{k}={v}" for k, v in cfg.agent.overrides)
    return f"{cfg.agent.name}{f' ({sets})' if sets else ''}, {cfg.episodes_per_mode} episodes per mode, seed {cfg.seed}"


def evaluate(cfg: EvalConfig, out_dir: Path | str, *, batch_size: int = DEFAULT_BATCH, executor=None,
             workers: int | None = None, backend: str = "local", address: str | None = None,
             progress: bool = True, max_batches: int | None = None, label: str | None = None) -> RunResult:  # fmt: skip
    """Run (or resume) ``cfg`` into ``out_dir``. ``executor`` shares workers across runs (else one is made
    with ``workers``/``backend`` and closed). ``max_batches`` stops after that many batches (a planned
    interruption; rerun to resume). Raises ValueError (bad agent overrides) or store.RunMismatch."""
    from tqdm import tqdm

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1; got {batch_size}")
    out_dir = Path(out_dir)
    agent = cfg.agent.build()  # bad overrides fail here, before anything is written
    ident = identity(cfg, agent)
    paper, paper_src = report.paper_reference(cfg.agent.name, ident.get("agent_params"))
    label = label or cfg.agent.name
    t_start = time.perf_counter()
    with store.FolderLock(out_dir):
        stored = store.check_identity(out_dir, ident, derived=("agent_params", "agent_params_digest", "world"))
        wanted = {(m, i) for m in cfg.modes for i in range(cfg.episodes_per_mode)}
        rows = [r for r in store.read_batches(out_dir) if (r["mode"], r["episode"]) in wanted]
        tasks = plan_batches(cfg, {(r["mode"], r["episode"]) for r in rows}, batch_size)
        prev = (stored or {}).get("execution", {})
        manifest = {
            "config": ident,
            "execution": {
                "batch_size": batch_size, "backend": backend if executor is None else type(executor).__name__,
                "workers": _n_workers(executor, workers, len(tasks)), "created": prev.get("created", _now()),
                "wall_s": prev.get("wall_s", 0.0), "episodes_run": prev.get("episodes_run", 0),
                "batch_compute_s": prev.get("batch_compute_s", 0.0), "batch_episode_slots": prev.get("batch_episode_slots", 0),
                "compile_s": prev.get("compile_s", []), "git_revisions": sorted({*prev.get("git_revisions", []), str(aio.git_revision())}),
            },
            "status": "running",
            "paper_reference": paper_src,
            **aio.run_metadata(),
        }  # fmt: skip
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
                _account(manifest["execution"], task, res, len(new))
                write_outputs(out_dir, cfg, rows, paper, paper_src, complete=len(rows) == len(wanted))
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
            e = manifest["execution"]
            e["wall_s"] = round(e["wall_s"] + wall, 3)
            e["episodes_run"] += n_run
            e["episodes_per_s"] = round(e["episodes_run"] / e["wall_s"], 4) if e["wall_s"] > 0 else None
            manifest["status"] = "complete" if complete else "partial"
            store.write_manifest(out_dir, manifest)
    return RunResult(out_dir, summary, store.sort_rows(rows, cfg.modes), complete, n_run, wall, manifest)


def _account(e: dict, task: BatchTask, res: Mapping, n_real: int) -> None:
    e["batch_compute_s"] = round(e["batch_compute_s"] + res["wall_s"], 3)
    e["batch_episode_slots"] += task.batch_size
    if res["compile_s"] > 0:
        e["compile_s"].append(round(res["compile_s"], 2))


def _n_workers(executor, workers: int | None, n_tasks: int) -> int:
    if executor is not None:
        return executor.workers
    n = executor_lib.default_workers() if workers is None else workers
    return min(n, max(1, n_tasks)) if n > 0 else 0  # no more processes than batches


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


# ---- the paper's ablation grid ------------------------------------------------------------------

RHO_SWEEP = (0.0, 0.1, 0.3, 0.8)  # at B0 = 0.8
B0_SWEEP = (0.0, 0.2, 0.4, 0.8)  # at rho_H = 0.3
DEFAULT_RHO, DEFAULT_B0 = 0.3, 0.8


def ablation_label(rho_h: float, b0: float, reset: bool = True) -> str:
    return f"rho_h={rho_h:g}_b0={b0:g}" + ("" if reset else "_no_reset")


def ablation_rows() -> list[tuple[str, str, float, float, bool]]:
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


@dataclass
class SweepResult:
    out_dir: Path
    summaries: dict  # run label -> summary["by_mode"]
    runs: dict  # run label -> RunResult
    wall_s: float


def _check_extra(extra: Mapping[str, Any] | None, owned: Sequence[str]) -> None:
    clash = sorted(set(extra or {}) & set(owned))
    if clash:
        raise ValueError(f"--set {clash[0]} is what this experiment varies; leave it out")


def ablate(out_dir: Path | str, *, episodes_per_mode: int = 120, seed: int = 0, modes: Sequence[str] = MODES,
           extra: Mapping[str, Any] | None = None, batch_size: int = DEFAULT_BATCH, workers: int | None = None,
           backend: str = "local", address: str | None = None, progress: bool = True, executor=None,
           factory: Callable | None = None) -> SweepResult:  # fmt: skip
    """Every ablation configuration as an ``evaluate`` run in ``out_dir/<label>``, then the ablation
    tables (pooled and per mode) beside the paper's in ``out_dir/ablation.md`` / ``.tex``."""
    _check_extra(extra, ("rho_h", "b0", "use_conditional_reset"))
    out_dir = Path(out_dir)
    cfgs = {label: EvalConfig(AgentSpec.of("active_inference", ov, factory), tuple(modes), episodes_per_mode, seed)
            for label, ov in ablation_configs(extra).items()}  # fmt: skip
    for cfg in cfgs.values():
        cfg.agent.build()  # every configuration valid before the first runs
    t0 = time.perf_counter()
    runs = _run_all(cfgs, out_dir, batch_size, executor, workers, backend, address, progress)
    summaries = {k: r.summary["by_mode"] for k, r in runs.items()}
    write_ablation_tables(out_dir, summaries, modes)
    return SweepResult(out_dir, summaries, runs, time.perf_counter() - t0)


def _run_all(cfgs: Mapping[str, EvalConfig], out_dir: Path, batch_size, executor, workers, backend, address, progress):
    own = executor is None
    ex = executor or executor_lib.make_executor(backend, workers, address)
    try:
        return {label: evaluate(cfg, out_dir / label, batch_size=batch_size, executor=ex, progress=progress, label=label)
                for label, cfg in cfgs.items()}  # fmt: skip
    finally:
        if own:
            ex.close()


def _mode_order(modes: Sequence[str]) -> list[str]:
    behaviour = [m for m in report.PAPER_MODE_ORDER if m in modes]
    return ([metrics.POOLED] if behaviour else []) + behaviour + [m for m in modes if m not in MODES]


def write_ablation_tables(out_dir: Path, summaries: Mapping[str, Mapping], modes: Sequence[str]) -> str:
    parts = [report.ablation_table(ablation_rows(), summaries, m) for m in _mode_order(modes)]
    md = "\n".join(p[0] for p in parts)
    aio.atomic_write_text(Path(out_dir) / "ablation.md", md)
    aio.atomic_write_text(Path(out_dir) / "ablation.tex", "\n".join(p[1] for p in parts))
    return md


# ---- everything ----------------------------------------------------------------------------------

BASELINE_AGENTS = ("reactive", "rule_based", "ppo_lstm", "active_inference")


def reproduce(out_dir: Path | str, *, episodes_per_mode: int = 120, seed: int = 0,
              agents: Sequence[str] = BASELINE_AGENTS, extra: Mapping[str, Any] | None = None,
              batch_size: int = DEFAULT_BATCH, workers: int | None = None, backend: str = "local",
              address: str | None = None, progress: bool = True, factory: Callable | None = None) -> Path:  # fmt: skip
    """The baseline table (``agents``), the ablation tables and the per-mode tables, ending in
    ``out_dir/REPRODUCTION.md``. ``extra`` overrides go to every active-inference configuration; "ours" in
    the baseline table is the ablation's rho_H = 0.3, B0 = 0.8 run (run once). Rerun to resume."""
    _check_extra(extra, ("rho_h", "b0", "use_conditional_reset"))
    unknown = [a for a in agents if a not in BASELINE_AGENTS]
    if unknown:
        raise ValueError(f"unknown agent {unknown[0]!r}; agents are {', '.join(BASELINE_AGENTS)}")
    out_dir = Path(out_dir)
    others = {a: EvalConfig(AgentSpec.of(a, None, factory), MODES, episodes_per_mode, seed) for a in agents if a != "active_inference"}
    for cfg in others.values():
        cfg.agent.build()  # an agent that cannot be built fails now, not after hours of ablation
    top = store.jsonable({"episodes_per_mode": episodes_per_mode, "seed": seed, "agents": list(agents), "extra": dict(extra or {})})
    with store.FolderLock(out_dir):
        stored = store.check_identity(out_dir, top)
        store.write_manifest(out_dir, {"config": top, "created": (stored or {}).get("created", _now()), **aio.run_metadata()})
    t0 = time.perf_counter()
    ex = executor_lib.make_executor(backend, workers, address)
    try:
        abl = ablate(out_dir / "ablation", episodes_per_mode=episodes_per_mode, seed=seed, extra=extra,
                     batch_size=batch_size, progress=progress, executor=ex, factory=factory)  # fmt: skip
        base_runs = _run_all(others, out_dir / "baseline", batch_size, ex, None, backend, address, progress)
    finally:
        ex.close()
    wall = time.perf_counter() - t0
    ours = ablation_label(DEFAULT_RHO, DEFAULT_B0)
    baseline = {a: r.summary["by_mode"] for a, r in base_runs.items()}
    if "active_inference" in agents:
        baseline["active_inference"] = abl.summaries[ours]
    runs = {f"baseline/{a}": r for a, r in base_runs.items()} | {f"ablation/{k}": r for k, r in abl.runs.items()}
    text = reproduction_md(baseline, abl.summaries, runs, wall, episodes_per_mode, dict(extra or {}), ex.workers)
    aio.atomic_write_text(out_dir / "REPRODUCTION.md", text)
    parts = [report.baseline_table(baseline, m) for m in _mode_order(MODES)]
    aio.atomic_write_text(out_dir / "baseline.md", "\n".join(p[0] for p in parts))
    aio.atomic_write_text(out_dir / "baseline.tex", "\n".join(p[1] for p in parts))
    return out_dir / "REPRODUCTION.md"


def throughput(runs: Mapping[str, RunResult]) -> dict:
    """Totals over the runs' manifests (every invocation that contributed): wall seconds, episodes,
    compile seconds, and the batch compute per padded episode slot."""
    ex = [r.manifest["execution"] for r in runs.values()]
    slots = sum(e["batch_episode_slots"] for e in ex)
    return {
        "wall_s": sum(e["wall_s"] for e in ex),
        "episodes": sum(e["episodes_run"] for e in ex),
        "compile_s": sum(sum(e["compile_s"]) for e in ex),
        "n_compiles": sum(len(e["compile_s"]) for e in ex),
        "compute_s_per_episode": (sum(e["batch_compute_s"] for e in ex) / slots) if slots else math.nan,
    }


def estimate_full_s(runs: Mapping[str, RunResult], episodes_per_mode: int, workers: int) -> float:
    """Wall time of the same runs at ``episodes_per_mode``: batch compute per episode slot (as measured),
    spread over the workers, plus each run's measured compile time once per worker in parallel."""
    t = throughput(runs)
    n_eps = sum(len(r.summary["by_mode"]) - 1 for r in runs.values()) * episodes_per_mode  # modes per run
    w = max(1, workers)  # workers compile in parallel, so compile time spreads over them too
    return (n_eps * t["compute_s_per_episode"] + t["compile_s"]) / w


def reproduction_md(baseline: Mapping, ablation: Mapping, runs: Mapping[str, RunResult], wall_s: float,
                    episodes_per_mode: int, extra: Mapping, workers: int) -> str:  # fmt: skip
    t = throughput(runs)
    rho = [ablation.get(ablation_label(r, DEFAULT_B0)) for r in RHO_SWEEP]
    b0 = [ablation.get(ablation_label(DEFAULT_RHO, b)) for b in B0_SWEEP]
    checks = report.orderings(baseline, rho, b0)
    est = estimate_full_s(runs, 120, workers)
    lines = [
        "# Reproduction of the paper's tables",
        "",
        f"{episodes_per_mode} episodes per behaviour mode ({5 * episodes_per_mode} per row; the paper: 120 / 600)"
        + (f"; active-inference overrides {dict(extra)} (not the paper's configuration)" if extra else "") + ".",
        "",
        f"- wall time of this call: {wall_s:.0f} s; over all calls that produced these runs: {t['wall_s']:.0f} s for "
        f"{t['episodes']} episodes ({t['episodes'] / t['wall_s']:.3f} episodes/s)" if t["wall_s"] else f"- wall time {wall_s:.0f} s",
        f"- batch compute {t['compute_s_per_episode']:.2f} s per episode slot; {t['n_compiles']} compilations, {t['compile_s']:.0f} s",
        f"- estimated wall time at 120 episodes per mode with {workers} worker(s) like these: {est / 3600:.1f} h",
        f"- git revision {aio.git_revision()}",
        "",
        "## The paper's orderings",
        "",
        report.orderings_md(checks),
        "## Comparison with the baselines (paper table 2, appendix D)",
        "",
        *(report.baseline_table(baseline, m)[0] for m in _mode_order(MODES)),
        "## Ablation (paper table 1, appendix C)",
        "",
        *(report.ablation_table(ablation_rows(), ablation, m)[0] for m in _mode_order(MODES)),
        "## Runs",
        "",
        "| run | status | episodes | wall s | episodes/s |",
        "|---|---|---|---|---|",
        *(f"| {k} | {r.manifest['status']} | {len(r.rows)} | {r.manifest['execution']['wall_s']:.0f} | "
          f"{r.manifest['execution'].get('episodes_per_s') or 0:.3f} |" for k, r in runs.items()),
        "",
    ]  # fmt: skip
    return "\n".join(lines)
