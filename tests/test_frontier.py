"""``aifdrive frontier``: the Pareto front and the dominance statement on hand-made points, and a tiny
sweep end to end (reactive at two safety margins, the three committed PPO-LSTM policies, two modes, one
episode each): a normal evaluate run folder per point, tables whose numbers are the run folders', a
figure, a resume that runs nothing."""

import json
import math

import numpy as np
import pytest

from aifdrive.agents.active_inference import make_params
from aifdrive.agents.ppo_lstm import DEFAULT_CHECKPOINT_DIR, checkpoint_path
from aifdrive.evaluation import frontier as fr
from aifdrive.evaluation import store
from aifdrive.viz import frontier as fr_fig

MODES = ("sudden_stop", "hesitant")


def _pt(agent, label, cr, cr_se, ttg, ttg_se=0.05):
    return {"agent": agent, "label": label, "collision_rate": {"mean": cr, "se": cr_se, "n": 10},
            "time_to_goal_s": None if ttg is None else {"mean": ttg, "se": ttg_se, "n": 10}}  # fmt: skip


def test_pareto_front_keeps_the_unbeaten_points_and_ties():
    pts = [_pt("a", "slow_safe", 0.0, 0.0, 12.0), _pt("a", "fast_risky", 0.3, 0.05, 6.0),
           _pt("a", "beaten", 0.3, 0.05, 8.0), _pt("a", "mid", 0.1, 0.03, 8.0), _pt("a", "mid_twin", 0.1, 0.03, 8.0),
           _pt("a", "all_collided", 1.0, 0.0, None)]  # fmt: skip
    assert [p["label"] for p in fr.pareto_front(pts)] == ["fast_risky", "mid", "mid_twin", "slow_safe"]
    assert fr.pareto_front([]) == []


def test_dominance_within_one_standard_error_and_the_time_slack():
    ours = [_pt("active_inference", "A", 0.10, 0.01, 8.0), _pt("active_inference", "B", 0.02, 0.01, 10.0)]
    base = [
        _pt("reactive", "dominated", 0.20, 0.02, 9.0),  # A is better on both
        _pt("reactive", "within_se", 0.09, 0.01, 8.05),  # A: CR 0.10 <= 0.09 + 0.01, TTG 8.0 <= 8.15
        _pt("reactive", "tie", 0.10, 0.0, 8.0),  # A equals it
        _pt("rule_based", "too_safe", 0.005, 0.005, 12.0),  # CR 0.02 > 0.005 + 0.005 for both
        _pt("rule_based", "too_fast", 0.15, 0.02, 7.85),  # A's TTG 8.0 > 7.85 + 0.1, B safer but slower
        _pt("ppo_lstm", "slack_edge", 0.02, 0.0, 9.9),  # B: TTG 10.0 <= 9.9 + 0.1 (just)
        _pt("ppo_lstm", "no_ttg", 1.0, 0.0, None),  # every run collided: dominated by any point with a TTG
    ]
    res = {r["label"]: r["dominated_by"] for r in fr.dominance(ours + base)}
    assert res == {"dominated": ["A"], "within_se": ["A"], "tie": ["A"], "too_safe": [], "too_fast": [],
                   "slack_edge": ["B"], "no_ttg": ["A", "B"]}  # fmt: skip
    assert not fr.dominates(_pt("active_inference", "X", 0.0, 0.0, None), base[0])  # no TTG cannot dominate


def test_the_active_inference_grid_holds_the_papers_seven_points():
    pts = fr.default_grid("active_inference")
    knobs = [p.knobs for p in pts]
    got = {(k["rho_h"], k["b0"]) for k in knobs if "rho_h" in k}
    paper = {(r, 0.8) for r in (0.0, 0.1, 0.3, 0.8)} | {(0.3, b) for b in (0.0, 0.2, 0.4, 0.8)}
    speeds = [k["desired_speed_mps"] for k in knobs if "desired_speed_mps" in k]
    assert paper <= got and len(got) + len(speeds) == len(pts) >= 9
    # the desired-speed sweep brackets the shipped speed, which is the default point (rho_H 0.3, B0 0.8)
    shipped = make_params().prefs.desired_speed_mps
    assert min(speeds) < shipped < max(speeds) and shipped not in speeds
    assert len(fr.default_grid("rule_based")) >= 5 and len(fr.default_grid("reactive")) >= 3
    ppo = fr.default_grid("ppo_lstm")  # the shipped policy first, then the committed knob policies
    assert [p.label for p in ppo] == ["collision_log_prob=-100", "collision_log_prob=-10", "collision_log_prob=-30"]
    # recorded inside the package, so a frontier run resumes from any checkout
    assert ppo[0].overrides["checkpoint_dir"] == "aifdrive:data/ppo_lstm"
    assert checkpoint_path(ppo[0].overrides["checkpoint_dir"]) == DEFAULT_CHECKPOINT_DIR


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("frontier")
    grid = {"reactive": [p for p in fr.default_grid("reactive") if p.knobs["safety_margin_m"] in (0.5, 2.0)]}
    kw = dict(agents=("reactive", "ppo_lstm"), episodes_per_mode=1, modes=MODES, grid=grid,
              batch_size=1, workers=0, progress=False)  # fmt: skip
    res = fr.frontier(out, **kw)
    fr_fig.figure(res.doc, out / "frontier.png")
    return out, res, kw


def test_every_point_is_an_evaluate_run_and_the_tables_come_from_them(sweep):
    out, res, _ = sweep
    assert all((out / f"frontier.{ext}").is_file() for ext in ("md", "json", "csv", "png", "json"))
    assert (out / "manifest.json").is_file()
    doc = json.loads((out / "frontier.json").read_text())
    assert [p["run_dir"] for p in doc["points"]] == [
        "reactive/safety_margin_m=0.5", "reactive/safety_margin_m=2", "ppo_lstm/collision_log_prob=-100",
        "ppo_lstm/collision_log_prob=-10", "ppo_lstm/collision_log_prob=-30"]
    cap_s = doc["time_limit_s"]
    md = (out / "frontier.md").read_text()
    for p in doc["points"]:
        config = json.loads((out / p["run_dir"] / "manifest.json").read_text())["config"]
        assert config["modes"] == list(MODES) and config["episodes_per_mode"] == 1
        knob = next(k for k in p["knobs"] if k != "checkpoint_dir")
        if p["agent"] != "ppo_lstm":
            assert config["overrides"] == p["knobs"] and config["agent_params"]["prefs"][knob] == p["knobs"][knob]
        rows = store.csv_to_rows((out / p["run_dir"] / "episodes.csv").read_text())
        assert p["n_episodes"] == len(rows) == 2 and p["complete"]
        assert p["collision_rate"]["mean"] == np.mean([r["collided"] for r in rows])
        ttg = [r["pass_time_s"] if r["passed"] else cap_s for r in rows if not r["collided"]]
        assert (p["time_to_goal_s"] is None) if not ttg else math.isclose(p["time_to_goal_s"]["mean"], np.mean(ttg))
        assert any(f"| {p['label']} |" in line and f"{p['collision_rate']['mean']:.3f}" in line for line in md.splitlines())
    assert set(doc["fronts"]) == {"reactive", "ppo_lstm"} and doc["dominance"] == []
    assert "No active-inference points" in md
    assert len((out / "frontier.csv").read_text().splitlines()) == 1 + len(doc["points"])


def test_resume_after_completion_does_no_work(sweep):
    out, _, kw = sweep
    before = (out / "frontier.json").read_text()
    res = fr.frontier(out, **kw)
    assert sum(r.episodes_run for r in res.runs.values()) == 0 and (out / "frontier.json").read_text() == before
    with pytest.raises(store.RunMismatch, match="episodes_per_mode"):
        fr.frontier(out, **{**kw, "episodes_per_mode": 2})
    with pytest.raises(store.RunMismatch, match="world_overrides"):  # -p is part of the sweep's identity
        fr.frontier(out, **{**kw, "world": {"max_steps": 20}})


def test_ppo_points_are_labelled_by_each_checkpoints_collision_knob(tmp_path):
    for name, reward in [("a", {"collision_penalty": 30.0}), ("b", {"name": "shared_preferences", "prefs": {"collision_log_prob": -300.0}}),
                         ("c", {"collision_penalty": 30.0})]:  # fmt: skip
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps({"reward": reward}))
    pts = fr.ppo_points([tmp_path / n for n in "abc"])
    assert [p.label for p in pts] == ["collision_penalty=30", "collision_log_prob=-300", "collision_penalty=30_c"]
    assert pts[0].overrides["checkpoint_dir"] == str((tmp_path / "a").resolve())  # outside the package: absolute
    with pytest.raises(ValueError, match="--ppo-checkpoints"):
        fr.ppo_points([tmp_path / "missing"])


def test_comparison_md_names_every_undominated_point():
    pts = [_pt("active_inference", "A", 0.1, 0.01, 8.0), _pt("reactive", "r1", 0.3, 0.02, 9.0), _pt("reactive", "r2", 0.0, 0.0, 12.0)]
    doc = {"agents": ["reactive", "active_inference"], "ttg_tol_s": 0.1, "points": pts, "dominance": fr.dominance(pts)}
    text = fr.comparison_md(doc)
    assert text.startswith("1 of 2 baseline points") and "| r2 |" in text and "**none**" in text
