"""Evaluation runs end to end: the five files, resume after an interruption, refusal of other arguments,
results independent of workers and batch size, the CLI, world overrides (``-p``), the Ray backend, one
tiny active-inference run.

Most runs use a cruise-and-brake driver defined here (it compiles in seconds); ``init``/``act`` are
module-level so every build shares one compiled function.
"""

import dataclasses
import json
import math
import socket
import sys
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

from aifdrive.agents import registry
from aifdrive.agents.base import Agent
from aifdrive.cli import app
from aifdrive.evaluation import batch, executor, run, spec, store, sweeps

MODES = ("hesitant", "sudden_stop", "none")
N = 5
FILES = ("episodes.csv", "summary.json", "manifest.json", "table.md", "table.tex")


def _init(key, params):
    return jnp.zeros(())


def _act(key, state, obs, params):
    """Hold speed (``accel``); brake hard while the pedestrian is visible (obs[6])."""
    a = jnp.where(obs[6] > 0.5, -6.0, params["accel_mps2"])
    return jnp.stack([a, 0.0]), state, {}


def brake_agent(name, env, accel_mps2=0.0, **unknown):
    if unknown:  # as registry agents do
        raise ValueError(f"unknown agent parameter {next(iter(unknown))!r}")
    return Agent(name, {"accel_mps2": jnp.float32(accel_mps2)}, _init, _act)


def config(**kw):
    return spec.EvalConfig(spec.AgentSpec.of("brake", kw.pop("overrides", None), brake_agent), MODES, N, 3, **kw)


def read(path, name):
    return (path / name).read_text()


def outcomes(path):
    """episodes.csv without the columns that say how it ran (timing, batch size)."""
    rows = store.csv_to_rows(read(path, "episodes.csv"))
    return [{k: v for k, v in r.items() if k not in store.TIMING_COLUMNS} for r in rows]


def same_floats(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            assert x[k] == y[k] or (isinstance(x[k], float) and math.isnan(x[k]) and math.isnan(y[k])), (k, x, y)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    res = run.evaluate(config(), out, batch_size=2, workers=0, progress=False)
    return out, res


def test_writes_the_five_files(full):
    out, res = full
    assert all((out / f).exists() for f in FILES) and res.complete and res.episodes_run == N * len(MODES)
    rows = store.csv_to_rows(read(out, "episodes.csv"))
    assert [(r["mode"], r["episode"]) for r in rows] == [(m, i) for m in MODES for i in range(N)]
    assert set(store.COLUMNS) <= set(rows[0]) and all(r["mean_plan_ms"] > 0 for r in rows)
    assert rows[0]["seed"] == spec.episode_seed(3, "hesitant", 0)
    summary = json.loads(read(out, "summary.json"))
    assert set(summary["by_mode"]) == {*MODES, "all"} and summary["by_mode"]["all"]["n_episodes"] == 2 * N
    none = summary["by_mode"]["none"]
    assert none["pass_rate"]["mean"] == 1.0 and none["min_distance_m"] is None and none["min_ttc_s"]["mean"] == 10.0
    manifest = json.loads(read(out, "manifest.json"))
    assert manifest["status"] == "complete" and manifest["config"]["episodes_per_mode"] == N
    assert manifest["config"]["agent_params_digest"] and manifest["versions"]["jax"] and "git_revision" in manifest
    assert manifest["execution"]["batch_size"] == 2 and manifest["execution"]["workers"] == 0
    assert "| No pedestrian | 5 | 0 |" in read(out, "table.md") and r"\begin{tabular}" in read(out, "table.tex")


def test_resume_after_an_interruption_gives_the_same_files(full, tmp_path):
    ref, _ = full
    part = run.evaluate(config(), tmp_path, batch_size=2, workers=0, progress=False, max_batches=2)
    assert not part.complete and len(part.rows) == 4
    assert json.loads(read(tmp_path, "manifest.json"))["status"] == "partial"
    # what a kill leaves behind: a half-written temporary file and the dead process's lock
    (tmp_path / "batches" / ".hesitant-00004-00004.csv.tmp999").write_text("agent,mo")
    (tmp_path / ".lock").write_text(f"{socket.gethostname()} {2**22 + 4321}")
    (tmp_path / ".summary.json.tmpab12").write_text("{")
    done = run.evaluate(config(), tmp_path, batch_size=2, workers=0, progress=False)
    assert done.complete and done.episodes_run == N * len(MODES) - 4
    assert not any(p.name.startswith(".") for p in [*tmp_path.iterdir(), *(tmp_path / "batches").iterdir()])
    for f in ("summary.json", "table.md", "table.tex"):
        assert read(tmp_path, f) == read(ref, f), f
    same_floats(outcomes(tmp_path), outcomes(ref))
    again = run.evaluate(config(), tmp_path, batch_size=2, workers=0, progress=False)  # nothing left to run
    assert again.episodes_run == 0 and read(tmp_path, "summary.json") == read(ref, "summary.json")


def test_other_arguments_in_the_same_folder_are_refused(full):
    out, _ = full
    with pytest.raises(store.RunMismatch, match="episodes_per_mode: 5 there vs 6 now"):
        run.evaluate(spec.EvalConfig(config().agent, MODES, 6, 3), out, workers=0, progress=False)
    with pytest.raises(store.RunMismatch, match=r"overrides.accel_mps2: '\(absent\)' there vs 1.0 now"):
        run.evaluate(config(overrides={"accel_mps2": 1.0}), out, workers=0, progress=False)


def test_results_do_not_depend_on_workers_or_batch_size(full, tmp_path):
    ref, _ = full
    res = run.evaluate(config(), tmp_path, batch_size=3, workers=2, progress=False)
    assert res.manifest["execution"]["workers"] == 2
    same_floats(outcomes(tmp_path), outcomes(ref))
    assert read(tmp_path, "summary.json") == read(ref, "summary.json")


def test_cli_evaluate_writes_the_files_and_rejects_bad_input(tmp_path, monkeypatch):
    monkeypatch.setitem(registry.AGENTS, "brake", lambda env, **kw: brake_agent("brake", env, **kw))
    args = ["evaluate", "--agent", "brake", "--episodes-per-mode", "2", "--modes", "sudden_stop", "--seed", "3",
            "--out", str(tmp_path), "--workers", "0", "--batch-size", "2", "--no-progress"]  # fmt: skip
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert all((tmp_path / f).exists() for f in FILES) and "Sudden Stop" in r.output
    r = CliRunner().invoke(app, [*args, "--set", "accel_mps2=1"])
    assert r.exit_code == 2 and "accel_mps2" in r.output and "there vs" in r.output
    r = CliRunner().invoke(app, [*args[:9], "--out", str(tmp_path / "x"), "--set", "bogus=1"])
    assert r.exit_code == 2 and "bogus" in r.output and not (tmp_path / "x").exists()
    r = CliRunner().invoke(app, [*args[:6], "hesitant,nope", "--out", str(tmp_path / "y")])
    assert r.exit_code == 2 and "nope" in r.output


class SeenWorld(NamedTuple):
    """Parameters of an agent that holds its speed and keeps the horizon of the world it models."""

    accel_mps2: jnp.ndarray
    model_max_steps: int

    def to_dict(self):
        return {"model_max_steps": self.model_max_steps}


def _hold(key, state, obs, params):
    return jnp.stack([params.accel_mps2, 0.0]), state, {}


def seen_world_agent(name, env):
    return Agent(name, SeenWorld(jnp.float32(0.0), int(env.max_steps)), _init, _hold)


@pytest.fixture(scope="module")
def short_world(tmp_path_factory):
    """A run in a world of 20 steps (a cruise reaches the goal after about 65)."""
    out = tmp_path_factory.mktemp("short")
    cfg = spec.EvalConfig(spec.AgentSpec.of("seen", None, seen_world_agent), MODES, 2, 3, {"max_steps": 20})
    run.evaluate(cfg, out, batch_size=2, workers=0, progress=False)
    return out, cfg


def test_world_overrides_reach_every_episode_not_the_built_agent(short_world):
    out, cfg = short_world
    rows = store.csv_to_rows(read(out, "episodes.csv"))
    assert len(rows) == 2 * len(MODES) and max(r["n_steps"] for r in rows) == 20  # every mode's world
    assert all(r["timed_out"] or r["collided"] for r in rows)
    assert batch._AGENTS[cfg.agent].params.model_max_steps == 150  # built for no world: episodes show it theirs
    config = json.loads(read(out, "manifest.json"))["config"]
    assert config["world_overrides"] == {"max_steps": 20} and config["world"]["max_steps"] == 20
    assert config["agent_params"] == {"model_max_steps": 150}  # the agent the batches ran
    assert json.loads(read(out, "summary.json"))["world_overrides"] == {"max_steps": 20}
    assert "seen, world max_steps=20, 2 episodes per mode" in read(out, "table.md")


def test_other_world_overrides_in_the_same_folder_are_refused(short_world, tmp_path, monkeypatch):
    out, cfg = short_world
    with pytest.raises(store.RunMismatch, match="world_overrides.max_steps: 20 there vs 30 now"):
        run.evaluate(spec.EvalConfig(cfg.agent, MODES, 2, 3, {"max_steps": 30}), out, workers=0, progress=False)
    monkeypatch.setitem(registry.AGENTS, "brake", lambda env, **kw: brake_agent("brake", env, **kw))
    args = ["evaluate", "--agent", "brake", "--episodes-per-mode", "1", "--modes", "sudden_stop",
            "--out", str(tmp_path), "--workers", "0", "--batch-size", "1", "--no-progress"]  # fmt: skip
    assert CliRunner().invoke(app, [*args, "-p", "max_steps=20"]).exit_code == 0
    before = {f: read(tmp_path, f) for f in FILES}
    for other in (["-p", "max_steps=30"], ["-p", "max_steps=20", "--param", "dt_s=0.05"], []):
        r = CliRunner().invoke(app, [*args, *other])
        assert r.exit_code == 2 and "world_overrides." in r.output and "there vs" in r.output, (other, r.output)
    assert {f: read(tmp_path, f) for f in FILES} == before


def seen_world_ablation_agent(name, env, rho_h=0.3, b0=0.8, use_conditional_reset=True):
    """``seen_world_agent`` under the ablation's overrides (which it ignores)."""
    return seen_world_agent(name, env)


def test_reproduce_and_its_ablation_run_every_configuration_in_the_overridden_world(tmp_path):
    path = sweeps.reproduce(tmp_path, episodes_per_mode=1, seed=3, agents=("active_inference",),
                            world={"max_steps": 20}, batch_size=1, workers=0, progress=False,
                            factory=seen_world_ablation_agent)  # fmt: skip
    runs = sorted(p.parent for p in (tmp_path / "ablation").glob("*/manifest.json"))
    assert len(runs) == len(sweeps.ablation_configs())
    for r in runs:
        config = json.loads(read(r, "manifest.json"))["config"]
        # the world reaches each episode; the agent is built for none (what it sees comes with each episode)
        assert config["world_overrides"] == {"max_steps": 20} and config["agent_params"] == {"model_max_steps": 150}
        assert max(row["n_steps"] for row in store.csv_to_rows(read(r, "episodes.csv"))) == 20
    assert json.loads(read(tmp_path, "manifest.json"))["config"]["world_overrides"] == {"max_steps": 20}
    assert "world overrides {'max_steps': 20}" in path.read_text()
    with pytest.raises(store.RunMismatch, match="world_overrides"):  # the sweep's own identity
        sweeps.reproduce(tmp_path, episodes_per_mode=1, seed=3, agents=("active_inference",), workers=0,
                         progress=False, factory=seen_world_ablation_agent)  # fmt: skip


def test_reproduce_takes_the_ablation_rows_a_frontier_run_already_ran(tmp_path):
    """A frontier point of exactly an ablation row's configuration is taken over, not run again; a point of
    another configuration (here another seed) is not."""
    world = {"max_steps": 20}
    cfgs = sweeps._ablation_evals(1, 3, sweeps.MODES, None, world, seen_world_ablation_agent)
    same, other = sweeps.ablation_label(0.3, 0.8), sweeps.ablation_label(0.0, 0.8)
    src = tmp_path / "frontier" / "active_inference"
    run.evaluate(cfgs[same], src / same, batch_size=1, workers=0, progress=False)
    run.evaluate(dataclasses.replace(cfgs[other], seed=4), src / other, batch_size=1, workers=0, progress=False)
    out = tmp_path / "reproduction"
    sweeps.reproduce(out, episodes_per_mode=1, seed=3, agents=("active_inference",), world=world, batch_size=1,
                     workers=0, progress=False, factory=seen_world_ablation_agent, reuse_from=src)  # fmt: skip
    taken = json.loads(read(out / "ablation" / same, "manifest.json"))["execution"]
    assert taken["reused_from"] == str((src / same).resolve())
    assert taken["episodes_run"] == json.loads(read(src / same, "manifest.json"))["execution"]["episodes_run"]
    assert read(out / "ablation" / same, "episodes.csv") == read(src / same, "episodes.csv")
    assert "reused_from" not in json.loads(read(out / "ablation" / other, "manifest.json"))["execution"]
    assert json.loads(read(out / "ablation" / other, "manifest.json"))["config"]["seed"] == 3


@pytest.mark.parametrize("command", [
    ["evaluate", "--agent", "reactive"],
    ["ablate", "--modes", "sudden_stop"],
    ["reproduce", "--agents", "reactive"],
])  # fmt: skip
@pytest.mark.parametrize("param,needle", [
    ("not_a_param=1", "not_a_param"), ("dt_s=abc", "dt_s"), ("dt_s=5", "dt_s"), ("max_steps=1.5", "max_steps"),
])  # fmt: skip
def test_bad_world_overrides_are_one_line_and_exit_2_before_anything_is_written(tmp_path, command, param, needle):
    out = tmp_path / "never"
    args = [*command, "--episodes-per-mode", "1", "--workers", "0", "--out", str(out), "-p", param]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2, r.output
    assert needle in r.output and len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
    assert not out.exists()


def test_ray_backend_gives_the_same_results(full, tmp_path):
    ray = pytest.importorskip("ray")
    from ray import cloudpickle  # Ray's own copy

    ref, _ = full
    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # Ray workers cannot import tests/
    try:
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
        with executor.make_executor("ray", workers=1) as pool:
            run.evaluate(config(), tmp_path, batch_size=2, executor=pool, progress=False)
    finally:
        ray.shutdown()
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    same_floats(outcomes(tmp_path), outcomes(ref))


def test_tiny_active_inference_run(tmp_path):
    """The real agent through the CLI; an episode's outcome does not depend on its batch-mates or its
    place in the batch (what a resume or another worker changes)."""
    sets = ["n_particles=8", "n_policies=8", "n_elites=2"]
    args = ["evaluate", "--agent", "active_inference", "--episodes-per-mode", "2", "--modes", "sudden_stop",
            "--out", str(tmp_path), "--workers", "0", "--batch-size", "2", "--no-progress"]  # fmt: skip
    r = CliRunner().invoke(app, [*args, *(x for s in sets for x in ("--set", s))])
    assert r.exit_code == 0, r.output
    assert all((tmp_path / f).exists() for f in FILES)
    assert "(0.008 ± 0.008)" in read(tmp_path, "table.md")  # the paper's CR of ours, sudden stop, beside ours
    manifest = json.loads(read(tmp_path, "manifest.json"))
    assert manifest["config"]["agent_params"]["belief"]["n_particles"] == 8
    rows = store.csv_to_rows(read(tmp_path, "episodes.csv"))
    agent = spec.AgentSpec.of("active_inference", spec.parse_set(sets))
    alone = batch.run_batch(batch.BatchTask(agent, "sudden_stop", (1,), (rows[1]["seed"],), 2))  # compiled already
    assert alone["compile_s"] == 0.0
    again = batch.batch_rows(batch.BatchTask(agent, "sudden_stop", (1,), (rows[1]["seed"],), 2), alone, "active_inference")[0]
    same_floats([{k: again[k] for k in rows[1] if k not in store.TIMING_COLUMNS}],
                [{k: rows[1][k] for k in rows[1] if k not in store.TIMING_COLUMNS}])
    assert np.isfinite(rows[0]["min_ttc_s"])
