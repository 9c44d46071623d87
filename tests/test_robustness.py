"""``aifdrive robustness`` end to end on a tiny sweep (the reactive agent, one fault, two modes, one episode
each): a normal evaluate run folder per point with the fault as its world override, tables whose numbers
are the run folders' episodes, a figure, a resume that runs nothing, and bad input refused in one line
before anything is written."""

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from aifdrive.cli import app
from aifdrive.evaluation import robustness as rob
from aifdrive.evaluation import store

MODES = "sudden_stop,hesitant"
ARGS = ["--agents", "reactive", "--faults", "miss", "--modes", MODES, "--episodes-per-mode", "1",
        "--workers", "0", "--batch-size", "1", "--no-progress"]  # fmt: skip
RUN_FILES = ("episodes.csv", "summary.json", "manifest.json", "table.md", "table.tex")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("robustness")
    r = CliRunner().invoke(app, ["robustness", "--out", str(out), *ARGS])
    assert r.exit_code == 0, r.output
    return out, r.output


def test_every_point_is_an_evaluate_run_with_its_fault(sweep):
    out, printed = sweep
    assert all((out / f"robustness.{ext}").exists() for ext in ("md", "json", "csv", "png"))
    assert "missed-detection probability" in printed and "4 points" in printed
    labels = ["fault_free", "miss_0.1", "miss_0.3", "miss_0.5"]
    for label in labels:
        run_dir = out / "reactive" / label
        assert all((run_dir / f).exists() for f in RUN_FILES), label
        config = json.loads((run_dir / "manifest.json").read_text())["config"]
        want = {} if label == "fault_free" else {"detect_miss_prob": float(label.split("_")[1])}
        assert config.get("world_overrides", {}) == want and config["modes"] == MODES.split(",")
        assert config["world"]["detect_miss_prob"] == want.get("detect_miss_prob", 0.0)


def test_table_numbers_come_from_the_run_folders(sweep):
    out, _ = sweep
    doc = json.loads((out / "robustness.json").read_text())
    assert [(p["fault"], p["level"]) for p in doc["points"]] == [("fault_free", 0.0), ("miss", 0.1), ("miss", 0.3), ("miss", 0.5)]
    cap_s = doc["time_limit_s"]
    assert cap_s == 15.0
    for p in doc["points"]:
        rows = store.csv_to_rows((out / p["run_dir"] / "episodes.csv").read_text())
        assert p["n_episodes"] == len(rows) == 2 and p["complete"]
        assert p["collision_rate"]["mean"] == np.mean([r["collided"] for r in rows])
        assert p["timeout_rate"]["mean"] == np.mean([r["timed_out"] for r in rows])
        ttg = [r["pass_time_s"] if r["passed"] else cap_s for r in rows if not r["collided"]]
        assert (p["time_to_goal_s"] is None) if not ttg else math.isclose(p["time_to_goal_s"]["mean"], np.mean(ttg))
        cr = f"{p['collision_rate']['mean']:.3f}"
        assert any(line.startswith(f"| Reactive | {p['level']:g} | 2 | {cr}") for line in (out / "robustness.md").read_text().splitlines())
    csv_rows = (out / "robustness.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + len(doc["points"]) and csv_rows[0].startswith("agent,fault,level")


def test_resume_after_completion_does_no_work(sweep):
    out, _ = sweep
    before = (out / "robustness.json").read_text()
    res = rob.robustness(out, agents=("reactive",), faults=("miss",), episodes_per_mode=1, modes=tuple(MODES.split(",")),
                         batch_size=1, workers=0, progress=False)  # fmt: skip
    assert sum(r.episodes_run for r in res.runs.values()) == 0
    assert (out / "robustness.json").read_text() == before
    with pytest.raises(store.RunMismatch, match="episodes_per_mode"):  # the sweep's own identity
        rob.robustness(out, agents=("reactive",), faults=("miss",), episodes_per_mode=2, modes=tuple(MODES.split(",")),
                       workers=0, progress=False)  # fmt: skip


@pytest.mark.parametrize("args,needle", [
    (["--agents", "reactive,robot"], "robot"), (["--faults", "miss,fog"], "fog"),
    (["--episodes-per-mode", "0"], "episodes-per-mode"), (["--modes", "nope"], "nope"),
])  # fmt: skip
def test_bad_input_is_one_line_and_exit_2_before_anything_is_written(tmp_path, args, needle):
    out = tmp_path / "never"
    r = CliRunner().invoke(app, ["robustness", "--out", str(out), "--workers", "0", *args])
    assert r.exit_code == 2, r.output
    assert needle in r.output and len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
    assert not out.exists()


def test_latency_levels_are_whole_steps():
    assert [rob.world_value("latency", lv) for lv in rob.FAULTS["latency"].levels] == [1, 2, 3]
    with pytest.raises(ValueError, match="whole number of steps"):
        rob.world_value("latency", 0.15)
