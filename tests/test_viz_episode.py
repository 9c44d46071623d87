"""``aifdrive run``: one tiny active-inference episode writes trace.csv and config.json (evaluation) and
episode.png and episode.gif (viz); the summary's numbers agree with the trace. Slow: it compiles the
agent's step for one episode (``pytest -m slow``)."""

import json

import imageio.v3 as iio
import pytest
from typer.testing import CliRunner

from aifdrive.cli import app
from aifdrive.evaluation import trace

pytestmark = pytest.mark.slow
runner = CliRunner()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    args = ["run", "--mode", "sudden_appearance", "--seed", "1", "--particles", "8", "--policies", "8",
            "-p", "max_steps=8", "--out", str(out)]  # fmt: skip
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return out, res.output


def test_run_writes_the_record_and_the_pictures(run_dir):
    out, output = run_dir
    assert sorted(p.name for p in out.iterdir()) == ["agent_info.npz", "config.json", "episode.gif", "episode.html", "episode.png", "trace.csv"]
    rows = trace.read_trace_csv(out / "trace.csv")
    assert list(rows[0])[: len(trace.TRACE_COLUMNS)] == list(trace.TRACE_COLUMNS)
    assert {"presence_belief", "action_lon_mps2", "action_lat_mps2", "plan_ms"} <= set(rows[0])
    assert iio.imread(out / "episode.gif").shape[0] == len(rows)  # one frame per row
    assert iio.imread(out / "episode.png").ndim == 3
    s = json.loads((out / "config.json").read_text())["summary"]
    assert output.startswith("active_inference, sudden_appearance") and s["outcome"] in output and s["ped_mode"] in output


def test_the_summary_agrees_with_the_trace(run_dir):
    out, _ = run_dir
    rows = trace.read_trace_csv(out / "trace.csv")
    cfg = json.loads((out / "config.json").read_text())
    s = cfg["summary"]
    assert cfg["agent"] == "active_inference" and cfg["seed"] == 1
    assert s["n_steps"] == len(rows) - 1
    last = rows[-1]
    assert s["outcome"] == trace.outcome_label(last["collided"] == 1, last["reached_goal"] == 1)
    assert s["min_distance_m"] == pytest.approx(min(r["distance_m"] for r in rows), abs=1e-5)
    assert s["min_ttc_s"] == pytest.approx(min(r["ttc_s"] for r in rows), abs=1e-5)
    assert (s["pass_time_s"] is None) == (not s["passed"])
