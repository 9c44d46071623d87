"""Bad input, table-driven: every command and option of the CLI, every ``--set`` / ``-p NAME=VALUE``
form, and the Gymnasium env's actions. Each case must exit with status 2 and one line on the output
that names the parameter (no traceback), before any compute starts, and leave the output folder as it
was: a sentinel file and an earlier run's files, byte for byte.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from aifdrive.cli import app

RUN_FILES = Path(__file__).resolve().parents[1] / "results" / "reproduction" / "baseline" / "reactive"
runner = CliRunner()

# world overrides: every command that takes -p meets the same forms
WORLD = [
    (["-p", "warp=1"], "warp"),  # unknown name
    (["-p", "dt_s"], "NAME=VALUE"),  # no value
    (["-p", "=0.1"], "NAME=VALUE"),  # no name
    (["-p", "dt_s=fast"], "dt_s"),  # wrong type
    (["-p", "max_steps=1.5"], "max_steps"),  # a float for an integer
    (["-p", "max_steps=true"], "max_steps"),
    (["-p", "dt_s=5"], "dt_s"),  # out of range
    (["-p", "dt_s=nan"], "dt_s"),
    (["-p", "occ_width_m=-inf"], "occ_width_m"),
    (["-p", "goal_x_m=-30"], "goal_x_m"),  # combination: the goal behind the start
    (["-p", "ped_v_max_lo_mps=9"], "ped_v_max_lo_mps"),  # combination: lo above hi
]
# agent overrides (--set KEY=VALUE) of the active-inference agent
AGENT = [
    (["--set", "rho_h"], "KEY=VALUE"),
    (["--set", "bogus=1"], "bogus"),
    (["--set", "temperature=abc"], "temperature"),  # wrong type
    (["--set", "horizon=1.5"], "horizon"),  # a float for an integer (a shape)
    (["--set", "n_particles=true"], "n_particles"),
    (["--set", "use_epistemic=2"], "use_epistemic"),  # an int for a switch
    (["--set", "temperature=0"], "temperature"),  # out of range
    (["--set", "n_particles=0"], "n_particles"),
    (["--set", "n_elites=200"], "n_elites"),  # combination: more elites than candidates (M = 100)
    (["--set", "policies=5", "--set", "n_elites=10"], "n_elites"),
    (["--set", "cross_speed_lo_mps=9"], "cross_speed_lo_mps"),  # above cross_speed_hi_mps
    (["--set", "p_detect_hidden=0.95"], "p_detect_hidden"),  # above p_detect
    (["--set", "n_particles=1"], "birth_fraction"),  # no particle left for the prior
]
BATCHING = [
    (["--backend", "mpi"], "--backend"),
    (["--address", "auto"], "--address"),
    (["--workers", "-1"], "--workers"),
    (["--batch-size", "0"], "--batch-size"),
    (["--episodes-per-mode", "0"], "--episodes-per-mode"),
    (["--seed", "-1"], "--seed"),
    (["--bogus"], "--bogus"),
]

CASES = [
    (["bogus"], "bogus"),
    *[(["simulate", *a, "--out", "{out}"], n) for a, n in [
        (["--mode", "jaywalker"], "--mode"),
        (["-p", "mode=1"], "--mode"),
        (["--seed", "-1"], "--seed"),
        (["--seed", str(2**32)], "seed"),
        (["--seed", "x"], "--seed"),
        (["--gif", "x"], "x"),  # a flag takes no value: an unexpected extra argument
        *WORLD,
    ]],
    (["simulate", "--out", "{file}"], "out"),
    *[(["run", *a, "--out", "{out}"], n) for a, n in [
        (["--mode", "jaywalker"], "--mode"),
        (["-p", "mode=1"], "--mode"),
        (["--seed", "-1"], "--seed"),
        (["--rho-h", "2"], "rho_h"),
        (["--rho-h", "nan"], "rho_h"),
        (["--b0", "-0.1"], "b0"),
        (["--particles", "0"], "particles"),
        (["--particles", "1.5"], "--particles"),
        (["--policies", "1"], "policies"),
        (["--policies", "200000"], "policies"),
        (["--agent", "robot"], "--agent"),
        (["--agent", "ppo_lstm", "--b0", "0.5"], "--b0"),  # an option the agent does not have
        (["--rho-h", "0.5", "--set", "rho_h=0.4"], "rho_h"),  # one parameter given twice
        (["--set", "bogus=1"], "bogus"),
        (["--suite", "nope"], "suite"),
        (["--suite", "varied", "--split", "test", "--seed", "2"], "--seed"),  # an even seed is train's
        (["--preset", "nope"], "--preset"),
        (["--agent", "reactive", "--preset", "paper"], "--preset"),  # an agent without presets
        (["--preset", "paper", "--set", "horizon=1.5"], "horizon"),  # the preset's overrides are checked with --set's
        *WORLD,
    ]],
    (["run", "--out", "{file}"], "out"),
    (["view", "{out}"], "RUN_DIR"),  # an evaluate folder, not a run's
    (["view", "{file}"], "RUN_DIR"),
    (["view", "--step", "-1", "{out}"], "--step"),
    *[(["bench", *a], n) for a, n in [
        (["--m", "1"], "--m"),
        (["--m", "5"], "--m"),  # fewer candidates than the planner's 10 elites
        (["--m", "200000"], "--m"),
        (["--n", "0"], "--n"),
        (["--n", "200000"], "--n"),
        (["--repeats", "0"], "--repeats"),
    ]],
    *[(["evaluate", "--agent", "active_inference", *a, "--out", "{out}"], n) for a, n in [
        (["--agent", "robot"], "robot"),
        (["--modes", "hesitant,nope"], "nope"),
        (["--modes", ","], "--modes"),
        (["--seed", str(2**31)], "seed"),
        (["-p", "mode=1"], "--modes"),
        (["--suite", "nope"], "suite"),
        (["--suite", "varied", "--split", "val"], "split"),
        (["--suite", "varied", "-p", "occ_length_m=8"], "occ_length_m"),  # a field the suite draws
        (["--preset", "nope"], "--preset"),
        *BATCHING, *WORLD, *AGENT,
    ]],
    *[([command, "--out", "{file}"], "out") for command in ("evaluate", "ablate", "reproduce")],
    (["evaluate", "--agent", "reactive", "--set", "bogus=1", "--out", "{out}"], "bogus"),
    (["evaluate", "--agent", "ppo_lstm", "--set", "bogus=1", "--out", "{out}"], "bogus"),
    *[(["ablate", *a, "--out", "{out}"], n) for a, n in [
        (["--set", "rho_h=0.5"], "rho_h"),  # what the ablation varies
        (["--modes", "nope"], "nope"),
        (["-p", "mode=1"], "--modes"),
        *BATCHING, *WORLD, *AGENT,
    ]],
    *[(["reproduce", *a, "--out", "{out}"], n) for a, n in [
        (["--agents", "reactive,robot"], "robot"),
        (["--set", "b0=0.5"], "b0"),
        (["-p", "mode=1"], "mode"),
        *BATCHING, *WORLD, *AGENT,
    ]],
    *[(["robustness", *a, "--out", "{out}"], n) for a, n in [
        (["--agents", "reactive,robot"], "robot"),
        (["--agents", ","], "--agents"),
        (["--faults", "noise,cosmic_rays"], "cosmic_rays"),
        (["--modes", "nope"], "nope"),
        *BATCHING,
    ]],
    (["robustness", "--out", "{file}"], "out"),
    *[(["frontier", *a, "--out", "{out}"], n) for a, n in [
        (["--agents", "reactive,robot"], "robot"),
        (["--agents", ","], "--agents"),
        (["--episodes-per-mode", "0"], "--episodes-per-mode"),
        (["--modes", "nope"], "nope"),
        (["--ppo-checkpoints", "/nonexistent/ppo"], "--ppo-checkpoints"),
        (["-p", "mode=1"], "--modes"),
        *BATCHING, *WORLD,
    ]],
    (["frontier", "--out", "{file}"], "out"),
    (["reproduce", "--frontier", "{out}", "--out", "{out}"], "--frontier"),  # a folder without frontier.json
    *[(["figures", *a, "--out", "{out}"], n) for a, n in [
        (["--search", "0"], "--search"),
        (["--search", "65"], "--search"),
        (["--seed", "-1"], "--seed"),
        (["--seed", str(2**32 - 2)], "seed"),  # the last seed searched is past 2**32
    ]],
    (["figures", "--out", "{file}"], "out"),
    *[(["train-ppo", *a, "--out", "{out}"], n) for a, n in [
        (["--timesteps", "0"], "--timesteps"),
        (["--seed", "-1"], "--seed"),
        (["--reward", "nope"], "--reward"),
        (["--collision-penalty", "5"], "--collision-penalty"),  # the shared reward's knob is the log-probability
        (["--reward", "legacy", "--collision-log-prob", "-5"], "--collision-log-prob"),
        (["--reward", "legacy", "--collision-penalty", "-1"], "--collision-penalty"),
        (["--collision-log-prob", "1"], "collision_log_prob"),
    ]],
    (["train-ppo", "--out", "{file}"], "out"),
]


def _case_id(case):
    return " ".join(case[0]).replace("{out}", "OUT").replace("{file}", "FILE").replace(" --out OUT", "")


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


class ComputeStarted(RuntimeError):
    pass


@pytest.fixture(autouse=True)
def no_compute(monkeypatch):
    """Every entry point to compute (or to writing a run folder) raises: a case that gets past the
    checks fails at once (exit code 1) instead of running."""

    def refuse(*args, **kwargs):
        raise ComputeStarted("compute started")

    targets = ["aifdrive.evaluation.simulate.simulate", "aifdrive.evaluation.single.run_episode",
               "aifdrive.evaluation.bench.time_agent_step", "aifdrive.evaluation.bench.pin_to_one_core",
               "aifdrive.evaluation.store.FolderLock", "aifdrive.viz.search.make_all",
               "aifdrive.viz.viewer.write_page"]  # fmt: skip
    try:
        import aifdrive.training.train  # noqa: F401  (needs torch: the "rl" extra)

        targets.append("aifdrive.training.train.train")
    except ImportError:
        pass
    for target in targets:
        monkeypatch.setattr(target, refuse)


@pytest.fixture
def out_dir(tmp_path):
    """An output folder holding a sentinel and an earlier run's files (as `evaluate` wrote them)."""
    out = tmp_path / "out"
    shutil.copytree(RUN_FILES, out)
    (out / "sentinel.txt").write_text("keep me\n")
    return out


@pytest.mark.parametrize("argv,needle", CASES, ids=[_case_id(c) for c in CASES])
def test_bad_input_exits_2_with_one_line_naming_the_parameter(argv, needle, out_dir, tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder\n")
    before, file_before = _snapshot(out_dir), a_file.read_bytes()
    argv = [a.replace("{out}", str(out_dir)).replace("{file}", str(a_file)) for a in argv]
    res = runner.invoke(app, argv)
    lines = res.output.strip().splitlines()
    assert res.exit_code == 2, res.output
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in res.output, res.output
    assert _snapshot(out_dir) == before and a_file.read_bytes() == file_before


def test_every_command_has_cases():
    names = {c.name or c.callback.__name__.replace("_", "-") for c in app.registered_commands}
    assert {"simulate", "run", "bench", "evaluate", "ablate", "reproduce", "figures", "train-ppo", "frontier"} <= names
    assert names <= {argv[0] for argv, _ in CASES}


# ---- the Gymnasium env: a bad action is refused and the state stays as it was ----


@pytest.fixture(scope="module")
def env():
    from aifdrive.world.gym_env import OccludedCrossingEnv

    e = OccludedCrossingEnv(mode="hesitant")
    e.reset(seed=0)
    return e


@pytest.mark.parametrize("action,needle", [
    ([np.nan, 0.0], "finite"), ([0.0, np.inf], "finite"), ([-np.inf, 0.0], "finite"),
    ([0.0, 0.0, 0.0], "shape (2,)"), ([[0.0, 0.0]], "shape (2,)"), ([], "shape (2,)"), (0.5, "shape (2,)"),
    (["fast", 0.0], "action"),
])  # fmt: skip
def test_gym_bad_action_raises_and_keeps_the_state(env, action, needle):
    import jax

    before = jax.tree.map(np.asarray, env.state)
    with pytest.raises(ValueError) as err:
        env.step(action)
    assert needle in str(err.value) and len(str(err.value).splitlines()) == 1
    after = jax.tree.map(np.asarray, env.state)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(before), jax.tree.leaves(after)))
    _, _, _, _, info = env.step(np.zeros(2, np.float32))  # still steps, finitely
    assert all(np.isfinite(v) for v in info.values() if isinstance(v, float))
