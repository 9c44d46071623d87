"""Command line: ``aifdrive COMMAND``. Commands only parse arguments and call library functions.

Bad input (an unknown mode, a parameter outside its range) ends with a one-line message naming the
parameter and exit code 2, before anything runs.
"""

from __future__ import annotations

import enum
import json
import inspect
from pathlib import Path
from typing import List, Optional, get_type_hints

import typer

from aifdrive import io as aio
from aifdrive.agents.registry import AGENTS
from aifdrive.cli_options import (
    BATCHING_OPTIONS,
    Batching,
    MODES_HELP,
    OneLineErrors,
    PRESET_HELP,
    SET_HELP,
    SPLIT_HELP,
    SUITE_HELP,
    WORLD_HELP,
    agent_overrides,
    bad_input,
    comma_list,
    command_modes,
    suite_world,
    world_overrides,
)
from aifdrive.world.params import MODE_NAMES


app = typer.Typer(
    cls=OneLineErrors,
    help="Active-inference driving past an occluded pedestrian (HRI '26), in JAX.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)

Mode = enum.Enum("Mode", {name: name for name in MODE_NAMES}, type=str)


@app.callback()
def _main() -> None:
    """Active-inference driving past an occluded pedestrian (HRI '26), in JAX."""


@app.command()
def simulate(
    mode: Mode = typer.Option("random", help="pedestrian behaviour mode"),
    seed: int = typer.Option(0, min=0, help="episode seed (same episode as gymnasium reset(seed=...))"),
    out: Path = typer.Option(Path("runs/sim"), help="output folder for trace.csv, config.json, episode.gif"),
    param: Optional[List[str]] = typer.Option(None, "--param", "-p", help="world parameter override NAME=VALUE (repeatable)"),
    gif: bool = typer.Option(True, help="write episode.gif"),
) -> None:
    """Drive one episode with a cruise driver (holds 10 m/s) and write its trace, config and GIF."""
    from aifdrive.evaluation import simulate as sim

    try:  # every input is checked before anything runs
        overrides = world_overrides(param, "set it with --mode")
        sim.check_inputs(mode.value, seed, out, overrides)
    except ValueError as err:
        raise bad_input(err) from None
    typer.echo(sim.simulate(mode.value, seed, out, overrides=overrides, gif=gif).summary())


@app.command()
def run(
    agent: str = typer.Option("active_inference", help=f"agent: {', '.join(AGENTS)}"),
    mode: Mode = typer.Option("random", help="pedestrian behaviour mode"),
    seed: int = typer.Option(0, min=0, help="episode seed"),
    rho_h: Optional[float] = typer.Option(None, "--rho-h", help="active_inference: rho_H in [0, 1] [default: 0.3]"),
    b0: Optional[float] = typer.Option(None, help="active_inference: initial belief B0(z_p) in [0, 1] [default: 0.8]"),
    particles: Optional[int] = typer.Option(None, help="active_inference: N, belief particles [default: 100]"),
    policies: Optional[int] = typer.Option(None, help="planners (not ppo_lstm): M, policies per CEM iteration [default: 100]"),
    set_: Optional[List[str]] = typer.Option(None, "--set", help="agent parameter override KEY=VALUE (repeatable)"),
    preset: Optional[str] = typer.Option(None, help=PRESET_HELP),
    out: Path = typer.Option(Path("runs/run"), help="output folder"),
    param: Optional[List[str]] = typer.Option(None, "--param", "-p", help="world parameter override NAME=VALUE (repeatable)"),
    gif: bool = typer.Option(True, help="write episode.gif (with the agent's particles, plan, B_t gauge where it has them)"),
    page: bool = typer.Option(True, help="write episode.html, the step-by-step page (aifdrive view)"),
    suite: Optional[str] = typer.Option(None, help="a family of worlds (aifdrive.world.suite): the world that episode "
                                                   "--seed of the suite drew (a suite run's seed column replays it)"),
    split: str = typer.Option("train", help="with --suite: the split of --seed (train: even seeds, test: odd)"),
) -> None:
    """Run one episode of an agent: print the outcome, write trace.csv, agent_info.npz, config.json,
    episode.png (trajectory, speed, B_t(z_p) or the actions), episode.gif and episode.html (the page that
    replays it step by step and, for active inference, says why it acts). An option that does not apply to
    the agent (e.g. --b0 for ppo_lstm) ends with exit code 2."""
    from aifdrive.evaluation import run as run_lib
    from aifdrive.evaluation import simulate as sim
    from aifdrive.evaluation import single, spec
    from aifdrive.viz import episode

    try:  # every input is checked before anything runs
        if agent not in AGENTS:
            raise ValueError(f"--agent must be one of {', '.join(AGENTS)}; got {agent!r}")
        overrides = world_overrides(param, "set it with --mode")
        env, seed = sim.check_inputs(mode.value, seed, out, overrides)
        model_env = env  # what the agent is built for; an episode shows it its own world's geometry, as in a batch
        if suite is not None:
            env = suite_world(suite, split, seed, mode.value, overrides)
        extra = agent_overrides(agent, preset, set_)
        options = [(o, k, v) for o, k, v in (("--rho-h", "rho_h", rho_h), ("--b0", "b0", b0),
                   ("--particles", "n_particles", particles), ("--policies", "n_policies", policies)) if v is not None]  # fmt: skip
        if policies is not None and "n_elites" not in extra:  # elites: a tenth of the policies, as by default
            options.append(("--policies", "n_elites", max(1, policies // 10)))
        agent_ = single.make_agent(agent, model_env, options, extra)
    except (ValueError, FileNotFoundError) as err:  # FileNotFoundError: --set checkpoint_dir=... of ppo_lstm
        raise bad_input(err) from None
    rec = single.run_episode(agent_, env, seed, explain=page)
    params, digest = run_lib.params_record(agent_)
    config = {"agent": agent_.name, "mode": mode.value, "seed": seed,
              **({"suite": suite, "split": split} if suite is not None else {}),
              "overrides": {k: v for _, k, v in options} | extra,
              **({"agent_params": params} if params is not None else {"agent_params_digest": digest})}  # fmt: skip
    s = single.write_episode(rec, env, out, config)
    episode.write_pictures(rec, env, out, title=f"{agent_.name}: {s['outcome']}", gif=gif)
    if page:
        from aifdrive.viz import viewer

        viewer.write_page(out)
    typer.echo(f"{agent_.name}, {mode.value} ({s['ped_mode']}) seed {seed}: {_episode_line(s, rec.explained)} -> {out}")


def _episode_line(s: dict, explained: bool) -> str:
    """What ``aifdrive run`` says of an episode's summary ``s`` (``single.write_episode``)."""
    pt = f"pass time {s['pass_time_s']:.1f} s" if s["passed"] else "no pass"
    scored = " with the page's runner-up scoring" if explained else ""
    return (f"{s['outcome']}, {pt}, min distance {s['min_distance_m']:.2f} m, min TTC {s['min_ttc_s']:.2f} s, "
            f"act {s['mean_plan_ms']:.1f} ms/step{scored} (compile {s['compile_s']:.1f} s, "
            f"{s['xla_compiles']['cache_hits']} of {s['xla_compiles']['n']} XLA compilations from the cache)")


@app.command()
def view(
    run_dir: Path = typer.Argument(..., help="a folder written by aifdrive run"),
    screenshot: Optional[Path] = typer.Option(None, help="also write a PNG of the page (needs playwright and Chromium)"),
    step: int = typer.Option(0, min=0, help="with --screenshot: the step shown"),
) -> None:
    """Write RUN_DIR/episode.html: one self-contained page (works offline) that replays the episode step by
    step with a slider, play / pause and the arrow keys; for active inference also its particles, the plan
    and its runner-up, B_t(z_p) and the mode shares, the EFE terms of both plans and a sentence on what decided."""
    from aifdrive.evaluation import single
    from aifdrive.viz import viewer

    missing = [n for n in ("trace.csv", "config.json") if not (run_dir / n).is_file()]
    if missing:
        raise bad_input(ValueError(f"RUN_DIR must be a folder written by aifdrive run; {run_dir} has no {', '.join(missing)}"))
    cfg = json.loads((run_dir / "config.json").read_text())
    if "world" not in cfg:
        raise bad_input(ValueError(f"RUN_DIR must be a folder written by aifdrive run; {run_dir}/config.json has no world "
                                    "(written by an older aifdrive: run the episode again)"))
    n_steps = cfg.get("summary", {}).get("n_steps", 0)
    if screenshot is not None and step > n_steps:
        raise bad_input(ValueError(f"--step must be in [0, {n_steps}] (the episode's steps); got {step}"))
    path = viewer.write_page(run_dir)
    extra = "" if (run_dir / single.AGENT_ARRAYS).exists() else f" (no {single.AGENT_ARRAYS}: the scene only)"
    typer.echo(f"{path} ({path.stat().st_size / 1e6:.2f} MB){extra}")
    if screenshot is not None:
        try:
            typer.echo(viewer.screenshot(path, screenshot, step))
        except Exception as err:  # no playwright, no Chromium, or a browser that would not start
            raise bad_input(ValueError(f"--screenshot: {err}".splitlines()[0])) from None


@app.command()
def bench(
    m: List[int] = typer.Option([100, 200, 400], "--m", help="M values (candidate policies)"),
    n: List[int] = typer.Option([100, 200, 300, 500], "--n", help="N values (particles)"),
    repeats: int = typer.Option(50, min=1, help="timed calls per cell, after compile"),
    json_out: bool = typer.Option(False, "--json", help="print JSON (a list of objects) instead of a table"),
    all_cores: bool = typer.Option(False, help="let XLA use every core (default: one core, comparable numbers)"),
) -> None:
    """Wall-clock time of one full agent step (belief update + planning, K = 8, T = 40) over an M x N grid,
    beside the paper's RTX 3090 numbers (table 2)."""
    import json

    from aifdrive.evaluation import bench as b

    try:  # every cell's agent can be built (M >= its elites, N and M in range) before the first compiles
        b.check_grid(m, n)
    except ValueError as err:
        raise bad_input(err) from None
    if not all_cores:
        b.pin_to_one_core()
    rows = [b.time_agent_step(mi, ni, repeats=repeats) for mi in m for ni in n]
    typer.echo(json.dumps(rows, indent=1) if json_out else b.format_table(rows))


# ---- evaluation: evaluate (aifdrive.evaluation.run), ablate, reproduce (aifdrive.evaluation.sweeps) ----

def _batch_command(command):
    """Register ``command(..., batching: Batching)`` as a command whose last options are Batching's
    fields; the backend and address are checked before the command runs."""
    sig = inspect.signature(command, eval_str=True)
    own = [p for p in sig.parameters.values() if p.name != "batching"]
    hints = get_type_hints(Batching)
    batch = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=opt, annotation=hints[name])
             for name, opt in zip(Batching._fields, BATCHING_OPTIONS)]  # fmt: skip

    def run(**kw):
        from aifdrive.evaluation import executor

        b = Batching(*(kw.pop(name) for name in Batching._fields))
        if b.backend not in executor.BACKENDS:
            raise bad_input(ValueError(f"--backend must be one of {', '.join(executor.BACKENDS)}; got {b.backend!r}"))
        if b.address and b.backend != "ray":
            raise bad_input(ValueError("--address needs --backend ray"))
        try:
            aio.check_out_dir(kw["out"])
        except ValueError as err:
            raise bad_input(err) from None
        return command(**kw, batching=b)

    run.__signature__ = sig.replace(parameters=[*own, *batch])
    run.__name__, run.__doc__ = command.__name__, command.__doc__
    return app.command()(run)


@_batch_command
def evaluate(
    agent: str = typer.Option("active_inference", help="agent name (aifdrive.agents.registry)"),
    episodes_per_mode: int = typer.Option(120, min=1, help="episodes of each mode (the paper: 120)"),
    modes: Optional[str] = typer.Option(None, help="all (the 5 behaviour modes) or a comma-separated list, e.g. "
                                                   "hesitant,none; default all, or with --suite the 5 and none"),
    seed: int = typer.Option(0, min=0, help="run seed; episode i of mode m gets a seed derived from (seed, m, i)"),
    out: Path = typer.Option(Path("runs/evaluate"), help="output folder (rerun the same command to resume)"),
    set_: Optional[List[str]] = typer.Option(None, "--set", help=SET_HELP),
    preset: Optional[str] = typer.Option(None, help=PRESET_HELP),
    param: Optional[List[str]] = typer.Option(None, "--param", "-p", help=WORLD_HELP),
    suite: Optional[str] = typer.Option(None, help=SUITE_HELP),
    split: str = typer.Option("train", help=SPLIT_HELP),
    *,
    batching: Batching,
) -> None:
    """Run N episodes of each mode; write episodes.csv, summary.json, manifest.json, table.md, table.tex (and,
    with --suite, worlds.csv: each episode's drawn world)."""
    from aifdrive.evaluation import run as run_lib
    from aifdrive.evaluation import spec

    try:
        agent_spec = spec.AgentSpec.of(agent, agent_overrides(agent, preset, set_))
        cfg = spec.EvalConfig(agent_spec, command_modes(modes, suite), episodes_per_mode, seed,
                              world_overrides(param, "choose the modes with --modes"), suite, split)  # fmt: skip
        res = run_lib.evaluate(cfg, out, **batching._asdict())
    except (ValueError, ImportError) as err:
        raise bad_input(err) from None
    typer.echo((out / "table.md").read_text())
    typer.echo(f"{'complete' if res.complete else 'partial'}: {len(res.rows)} episodes ({res.episodes_run} run now, "
               f"{res.wall_s:.0f} s) -> {out}")  # fmt: skip


@_batch_command
def ablate(
    out: Path = typer.Option(Path("runs/ablate"), help="output folder (a subfolder per configuration)"),
    episodes_per_mode: int = typer.Option(120, min=1, help="episodes of each mode per configuration"),
    seed: int = typer.Option(0, min=0, help="run seed (the same episodes for every configuration)"),
    modes: str = typer.Option("all", help="all or a comma-separated list of modes"),
    set_: Optional[List[str]] = typer.Option(None, "--set", help="active-inference override for every configuration"),
    param: Optional[List[str]] = typer.Option(None, "--param", "-p", help=WORLD_HELP),
    *,
    batching: Batching,
) -> None:
    """The paper's ablation: rho_H in {0, 0.1, 0.3, 0.8} at B0 = 0.8, B0 in {0, 0.2, 0.4, 0.8} at rho_H = 0.3,
    and Conditional Reset off; tables beside the paper's in OUT/ablation.md and OUT/ablation.tex."""
    from aifdrive.evaluation import spec, sweeps

    try:
        res = sweeps.ablate(out, episodes_per_mode=episodes_per_mode, seed=seed, modes=spec.parse_modes(modes),
                            extra=spec.parse_set(set_), world=world_overrides(param, "choose the modes with --modes"),
                            **batching._asdict())  # fmt: skip
    except (ValueError, ImportError) as err:
        raise bad_input(err) from None
    typer.echo((out / "ablation.md").read_text().split("\n### ")[0])
    typer.echo(f"{len(res.runs)} configurations, {res.wall_s:.0f} s -> {out}")


@_batch_command
def reproduce(
    out: Path = typer.Option(Path("runs/reproduce"), help="output folder; ends in OUT/REPRODUCTION.md"),
    episodes_per_mode: int = typer.Option(120, min=1, help="episodes of each mode per row (the paper: 120)"),
    seed: int = typer.Option(0, min=0, help="run seed"),
    agents: str = typer.Option(",".join(AGENTS), help="baseline-table agents, comma-separated"),
    set_: Optional[List[str]] = typer.Option(None, "--set", help="active-inference override (every ablation row and ours)"),
    param: Optional[List[str]] = typer.Option(None, "--param", "-p", help=WORLD_HELP),
    frontier: Optional[Path] = typer.Option(None, help="a frontier run folder: REPRODUCTION.md states its dominance "
                                            "comparison, and the ablation rows it already ran are taken from it"),
    suite: Optional[str] = typer.Option(None, help=SUITE_HELP),
    split: str = typer.Option("train", help=SPLIT_HELP),
    *,
    batching: Batching,
) -> None:
    """The baseline table, the ablation tables and the per-mode tables, beside the paper, in one resumable
    command; writes OUT/REPRODUCTION.md."""
    from aifdrive.evaluation import frontier as fr
    from aifdrive.evaluation import spec, sweeps

    try:
        names = comma_list(agents)
        comparison = None if frontier is None else fr.comparison_md(fr.read(frontier))
        path = sweeps.reproduce(out, episodes_per_mode=episodes_per_mode, seed=seed, agents=names,
                                extra=spec.parse_set(set_), world=world_overrides(param, "reproduce runs every mode"),
                                frontier_md=comparison, reuse_from=None if frontier is None else frontier / "active_inference",
                                suite=suite, split=split, **batching._asdict())  # fmt: skip
    except (ValueError, ImportError) as err:
        raise bad_input(err) from None
    typer.echo(path.read_text().split("\n## Comparison")[0])
    typer.echo(f"-> {path}")


@_batch_command
def robustness(
    out: Path = typer.Option(Path("runs/robustness"), help="output folder: robustness.md/.json/.csv/.png, a run folder per point"),
    episodes_per_mode: int = typer.Option(40, help="episodes of each mode per point"),
    seed: int = typer.Option(0, min=0, help="run seed (the same episodes at every point)"),
    agents: str = typer.Option(",".join(AGENTS), help="agents, comma-separated"),
    faults: str = typer.Option("noise,miss,latency,phantom,automotive",
                               help="sensor faults, comma-separated (3 levels each; automotive: noise, miss and phantoms at once)"),
    told: bool = typer.Option(True, help="also our agent told each fault (its sensor model set to it)"),
    modes: Optional[str] = typer.Option(None, help=MODES_HELP),
    suite: Optional[str] = typer.Option(None, help=SUITE_HELP),
    split: str = typer.Option("train", help=SPLIT_HELP),
    *,
    batching: Batching,
) -> None:
    """Each agent under each sensor fault (measurement noise, missed detections, latency, phantoms) at three
    levels, one fault at a time, beside the fault-free world: CR, timeouts, time to goal, PT in
    OUT/robustness.md (and .json, .csv), the figure OUT/robustness.png. Rerun to resume."""
    from aifdrive.evaluation import robustness as rob

    try:
        res = rob.robustness(out, agents=comma_list(agents), faults=comma_list(faults), episodes_per_mode=episodes_per_mode,
                             seed=seed, modes=command_modes(modes, suite), told=told, suite=suite, split=split,
                             **batching._asdict())  # fmt: skip
    except (ValueError, ImportError) as err:
        raise bad_input(err) from None
    from aifdrive.viz import robustness as rob_fig

    rob_fig.figure(res.doc, out / "robustness.png")
    typer.echo((out / "robustness.md").read_text())
    typer.echo(f"{len(res.runs)} points, {res.wall_s:.0f} s -> {out}")


@_batch_command
def frontier(
    out: Path = typer.Option(Path("runs/frontier"), help="output folder: frontier.md/.json/.csv/.png, a run folder per point"),
    episodes_per_mode: int = typer.Option(120, help="episodes of each mode per point"),
    seed: int = typer.Option(0, min=0, help="run seed (the same episodes at every point)"),
    agents: str = typer.Option(",".join(AGENTS), help="agents, comma-separated"),
    ppo_checkpoints: Optional[str] = typer.Option(None, help="PPO-LSTM checkpoint folders, comma-separated [default: the shipped policy]"),
    modes: Optional[str] = typer.Option(None, help=MODES_HELP),
    param: Optional[List[str]] = typer.Option(None, "--param", "-p", help=WORLD_HELP),
    suite: Optional[str] = typer.Option(None, help=SUITE_HELP),
    split: str = typer.Option("train", help=SPLIT_HELP),
    *,
    batching: Batching,
) -> None:
    """Each agent swept over its own risk knob (active inference: B0 x rho_H; rule-based: zone speed;
    reactive: safety margin; PPO-LSTM: a point per checkpoint): collision rate against time to goal, each
    agent's Pareto front, and whether every baseline point is dominated by an active-inference point, in
    OUT/frontier.md (and .json, .csv, .png). Rerun to resume."""
    from aifdrive.evaluation import frontier as fr

    try:
        res = fr.frontier(out, agents=comma_list(agents), episodes_per_mode=episodes_per_mode, seed=seed,
                          modes=command_modes(modes, suite), ppo_checkpoints=comma_list(ppo_checkpoints),
                          world=world_overrides(param, "choose the modes with --modes"), suite=suite, split=split,
                          **batching._asdict())  # fmt: skip
    except (ValueError, ImportError) as err:
        raise bad_input(err) from None
    from aifdrive.viz import frontier as fr_fig

    fr_fig.figure(res.doc, out / "frontier.png")
    typer.echo((out / "frontier.md").read_text())
    typer.echo(f"{len(res.runs)} points, {res.wall_s:.0f} s -> {out}")


@app.command()
def figures(
    out: Path = typer.Option(Path("docs/figures"), help="output folder for figure_{1,4,5,6,7}.{png,pdf}, animation.gif/.mp4, figures.json"),
    seed: int = typer.Option(0, min=0, help="first seed searched (seeds SEED .. SEED + SEARCH - 1, mode random)"),
    search: int = typer.Option(8, min=1, max=64, help="seeds searched per figure for the episode that shows its point"),
    animate: bool = typer.Option(True, help="write animation.gif (and .mp4 where imageio-ffmpeg is installed)"),
) -> None:
    """Regenerate the paper's figures 1, 4, 5, 6, 7 and an episode animation from the project's own runs
    (fixed seeds; which seed each figure shows, and why, is written to figures.json)."""
    import time

    from aifdrive.evaluation import simulate as sim
    from aifdrive.viz import search as seed_search

    try:  # every input is checked before anything runs
        sim.validate_seed(seed)
        sim.validate_seed(seed + search - 1)
        aio.check_out_dir(out)
    except ValueError as err:
        raise bad_input(err) from None
    t0 = time.perf_counter()
    rec = seed_search.make_all(out, seed, n_search=search, animate=animate, progress=lambda m: typer.echo(m, err=True))
    for n in (1, 4, 5, 6):
        f = rec[f"figure_{n}"]
        typer.echo(f"figure {n}: seed {f['seed']}" + ("" if f.get("decisive", True) else " (not decisive; see figures.json)"))
    typer.echo(f"{len(rec['files'])} files in {time.perf_counter() - t0:.0f} s -> {out}")


@app.command("train-ppo")
def train_ppo(
    timesteps: int = typer.Option(1_000_000, min=1, help="total environment steps (the shipped checkpoint: 1,000,000)"),
    seed: int = typer.Option(0, min=0, help="training seed (torch init, env keys, exploration)"),
    out: Path = typer.Option(Path("runs/ppo_lstm"), help="output folder: model.zip, policy.npz, config.json, curve.csv/png, eval.json"),
    reward: str = typer.Option("shared_preferences", help="reward: shared_preferences (the planners' -log P_d) or legacy (the shipped policy's)"),
    collision_log_prob: Optional[float] = typer.Option(None, help="shared_preferences: log P_d(o_c = 1) [default: -100]"),
    collision_penalty: Optional[float] = typer.Option(None, help="legacy: reward lost on a collision [default: 10]"),
) -> None:
    """Train the PPO-LSTM baseline (sb3-contrib RecurrentPPO, random mode per episode, one torch thread) and
    export its actor for the JAX agent; needs torch and sb3-contrib (the package's "rl" extra)."""
    from aifdrive.training.reward import make_reward

    try:
        cfg = make_reward(reward, collision_log_prob=collision_log_prob, collision_penalty=collision_penalty)
        aio.check_out_dir(out)
    except ValueError as err:
        raise bad_input(err) from None
    try:
        from aifdrive.training import train as training
    except ImportError as err:  # torch / sb3-contrib missing
        hint = f"PPO-LSTM training needs torch and sb3-contrib: pip install -e '.[rl]' ({err})"
        raise bad_input(ImportError(hint)) from None
    path = training.train(timesteps=timesteps, seed=seed, out_dir=out, reward=cfg)
    typer.echo(f"PPO-LSTM written to {path}")


if __name__ == "__main__":
    app()
