"""``aifdrive simulate``: writes trace.csv, config.json and episode.gif; replays the Gymnasium episode
of the same seed; bad input ends with a one-line message and exit code 2, before anything is written."""

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

import aifdrive
from aifdrive import io as aio
from aifdrive.cli import app
from aifdrive.cli_options import parse_overrides
from aifdrive.evaluation import trace
from aifdrive.world import make_params

REQUIRED = ["t_s", "ego_x_m", "ego_y_m", "ego_vx_mps", "ego_vy_mps", "ped_x_m", "ped_y_m", "ped_vx_mps",
            "ped_vy_mps", "ped_visible", "collided", "ped_exists", "reached_goal", "distance_m", "ttc_s"]  # fmt: skip

runner = CliRunner()


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "run"
    res = runner.invoke(app, ["simulate", "--mode", "sudden_stop", "--seed", "0", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out, res.output


def test_simulate_writes_the_three_files(sim_dir):
    out, output = sim_dir
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "episode.gif", "trace.csv"]
    with open(out / "trace.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert set(REQUIRED) <= set(rows[0]) and list(rows[0]) == list(trace.TRACE_COLUMNS)
    assert float(rows[0]["t_s"]) == 0 and float(rows[0]["ego_x_m"]) == -25  # the initial state is row 0
    assert [int(r["step"]) for r in rows] == list(range(len(rows)))
    assert all(float(r["ego_vx_mps"]) == 10 for r in rows)  # cruise
    last = rows[-1]
    word = trace.outcome_label(last["collided"] == "1", last["reached_goal"] == "1")
    assert word in output and f"t = {float(last['t_s']):.1f} s" in output
    assert sum(r["collided"] == "1" for r in rows) <= 1  # the trace stops at the end of the episode
    import imageio.v3 as iio

    assert iio.imread(out / "episode.gif").shape[0] == len(rows)  # one frame per row


def test_config_records_everything_to_reproduce(sim_dir):
    out, _ = sim_dir
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["seed"] == 0 and cfg["mode"] == "sudden_stop"
    assert cfg["params"] == make_params("sudden_stop").to_dict()
    assert {"python", "jax", "gymnasium", "numpy", "aifdrive"} <= set(cfg["versions"])
    assert "git_revision" in cfg and isinstance(cfg["command"], list)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # atomic writes leave no temporaries


def test_simulate_replays_the_gymnasium_episode_of_the_same_seed(tmp_path):
    res = runner.invoke(app, ["simulate", "--mode", "random", "--seed", "3", "--out", str(tmp_path), "--no-gif"])
    assert res.exit_code == 0, res.output
    rows = trace.read_trace_csv(tmp_path / "trace.csv")
    assert not (tmp_path / "episode.gif").exists()
    env = gym.make(aifdrive.ENV_ID, mode="random")
    _, info = env.reset(seed=3)
    infos = [info]
    for _ in range(len(rows) - 1):
        _, _, term, trunc, info = env.step(np.zeros(2, np.float32))
        infos.append(info)
    assert term or trunc
    for r, i in zip(rows, infos):
        for k in ("ped_x_m", "ped_y_m", "ped_vy_mps", "ped_visible", "collided", "reached_goal", "ttc_s"):
            assert r[k] == pytest.approx(float(i[k]), rel=1e-5, abs=1e-5), k


@pytest.mark.parametrize("args,needle", [
    (["--mode", "jaywalker"], "sudden_stop"),
    (["-p", "dt_s=-0.1"], "dt_s"),
    (["-p", "occ_length_m=0"], "occ_length_m"),
    (["-p", "occ_width_m=0"], "occ_width_m"),
    (["-p", "dt_s"], "NAME=VALUE"),
    (["-p", "dt_s=fast"], "dt_s"),
    (["-p", "warp=1"], "warp"),
    (["-p", "mode=1"], "--mode"),
    (["--seed", "-1"], "seed"),
])  # fmt: skip
def test_bad_input_is_a_clear_message_and_exit_code_2(tmp_path, args, needle):
    out = tmp_path / "never"
    res = runner.invoke(app, ["simulate", *args, "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert needle in res.output
    assert "Traceback" not in res.output and not out.exists()


def test_out_must_not_be_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    res = runner.invoke(app, ["simulate", "--out", str(f)])
    assert res.exit_code == 2 and "directory" in res.output


def test_help_lists_simulate():
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0 and "simulate" in res.output


def test_parse_overrides_types():
    assert parse_overrides(["dt_s=0.05", "max_steps=200"]) == {"dt_s": 0.05, "max_steps": 200}
    assert isinstance(parse_overrides(["max_steps=200"])["max_steps"], int)


def test_trace_round_trip_with_extra_columns(tmp_path):
    rows = [{"t_s": 0.0, "x": 1.5, "flag": True, "d": math.inf}, {"t_s": 0.1, "x": 2.0, "flag": False, "d": 1.0, "belief": 0.8}]
    trace.write_trace_csv(tmp_path / "t.csv", rows)
    back = trace.read_trace_csv(tmp_path / "t.csv")
    assert list(back[0]) == ["t_s", "x", "flag", "d", "belief"]
    assert back[0]["flag"] == 1 and back[0]["d"] == math.inf and math.isnan(back[0]["belief"]) and back[1]["belief"] == 0.8
    aio.write_json(tmp_path / "c.json", {"a": np.float32(1.5), "b": np.arange(3), "c": math.inf})
    assert json.loads((tmp_path / "c.json").read_text()) == {"a": 1.5, "b": [0, 1, 2], "c": "inf"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json", "t.csv"]
