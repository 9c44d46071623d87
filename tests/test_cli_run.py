"""``aifdrive run --agent NAME`` for every registered agent: one short episode each writes trace.csv,
config.json, episode.png and episode.gif and names the agent; options that do not apply to the chosen
agent, and conflicting ones, end with exit code 2 before anything is written."""

import json

import imageio.v3 as iio
import numpy as np
import pytest
from typer.testing import CliRunner

from aifdrive.agents.registry import AGENTS
from aifdrive.cli import app
from aifdrive.evaluation import trace
from aifdrive.viz import animation

runner = CliRunner()
TINY = {"active_inference": ["--particles", "8", "--policies", "8"], "reactive": ["--policies", "8"],
        "rule_based": ["--policies", "8"], "ppo_lstm": []}  # fmt: skip


# active inference compiles for ~20 s of CPU: its end-to-end run is slow here and in test_viz_episode;
# test_options_reach_the_active_inference_agent is its fast check
@pytest.mark.parametrize("agent", [pytest.param(a, marks=pytest.mark.slow) if a == "active_inference" else a for a in AGENTS])
def test_run_each_agent_writes_the_record_and_names_the_agent(agent, tmp_path):
    out = tmp_path / agent
    args = ["run", "--agent", agent, "--mode", "hesitant", "--seed", "2", "-p", "max_steps=6", *TINY[agent], "--out", str(out)]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["agent_info.npz", "config.json", "episode.gif", "episode.html", "episode.png", "trace.csv"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["agent"] == agent and res.output.startswith(f"{agent}, hesitant (hesitant) seed 2:")
    rows = trace.read_trace_csv(out / "trace.csv")
    assert iio.imread(out / "episode.gif").shape[0] == len(rows) == cfg["summary"]["n_steps"] + 1
    has_belief = agent == "active_inference"
    assert np.isnan(rows[1]["presence_belief"]) != has_belief
    assert ("agent_params" in cfg) != (agent == "ppo_lstm")  # PPO's parameters are weights: a digest
    if agent != "ppo_lstm":
        assert cfg["overrides"]["n_policies"] == 8 and cfg["overrides"]["n_elites"] == 1
    s = cfg["summary"]
    assert s["max_y_m"] == pytest.approx(max(r["ego_y_m"] for r in rows), abs=1e-6)
    assert s["min_centre_distance_m"] >= s["min_distance_m"]


def test_options_reach_the_active_inference_agent(tmp_path, monkeypatch):
    from aifdrive.evaluation import single

    seen = {}

    def stop(agent, env, seed, **_):  # the episode itself is the slow test above
        seen.update(agent=agent, seed=seed, max_steps=int(env.max_steps))
        raise SystemExit(0)

    monkeypatch.setattr(single, "run_episode", stop)
    args = ["run", "--rho-h", "0.1", "--b0", "0.4", "--particles", "12", "--policies", "30", "--set", "use_epistemic=false",
            "--seed", "5", "-p", "max_steps=9", "--out", str(tmp_path / "run")]  # fmt: skip
    assert runner.invoke(app, args).exit_code == 0
    p = seen["agent"].params
    assert seen["agent"].name == "active_inference" and (seen["seed"], seen["max_steps"]) == (5, 9)
    assert (p.hyp.rho_h, p.belief.b0, p.belief.n_particles) == (0.1, 0.4, 12)
    assert (p.planner.n_policies, p.planner.n_elites, p.prefs.use_epistemic) == (30, 3, False)
    assert p.env.max_steps == 9  # the agent models the world it drives in


def test_the_paper_preset_is_the_open_loop_planner_and_set_goes_over_it(tmp_path, monkeypatch):
    """``--preset paper`` builds the agent ``OPEN_LOOP`` gives, and a ``--set`` of one of its keys wins."""
    from aifdrive.agents import active_inference
    from aifdrive.evaluation import single

    seen = {}

    def stop(agent, env, seed, **_):
        seen["agent"] = agent
        raise SystemExit(0)

    monkeypatch.setattr(single, "run_episode", stop)
    args = ["run", "--preset", "paper", "--set", "meas_std_m=0.3", "--out", str(tmp_path / "run")]
    assert runner.invoke(app, args).exit_code == 0
    want = active_inference.make(**{**active_inference.OPEN_LOOP, "meas_std_m": 0.3}).params
    assert seen["agent"].params == want
    assert not seen["agent"].params.prefs.observation_aware and seen["agent"].params.planner.lateral_primitive_share == 0


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--agent", "ppo_lstm", "--b0", "0.5"], "--b0 does not apply to agent ppo_lstm"),
        (["--agent", "ppo_lstm", "--policies", "8"], "--policies does not apply to agent ppo_lstm"),
        (["--agent", "reactive", "--rho-h", "0.1"], "--rho-h does not apply to agent reactive"),
        (["--agent", "rule_based", "--particles", "8"], "--particles does not apply to agent rule_based"),
        (["--agent", "reactive", "--set", "b0=0.5"], "unknown agent parameter 'b0'"),
        (["--agent", "ppo_lstm", "--set", "b0=0.5"], "unknown ppo_lstm parameter 'b0'"),
        (["--b0", "0.2", "--set", "b0=0.5"], "--b0 and --set b0 both set b0"),
        (["--agent", "cruise"], "--agent must be one of reactive, rule_based, ppo_lstm, active_inference"),
        (["--b0", "1.5"], "b0 must be in [0.0, 1.0]"),
        (["--agent", "ppo_lstm", "--set", "checkpoint_dir=/nonexistent"], "no PPO-LSTM policy at /nonexistent"),
    ],
)
def test_options_that_do_not_apply_exit_2_before_anything_is_written(tmp_path, args, needle):
    out = tmp_path / "run"
    res = runner.invoke(app, ["run", *args, "--out", str(out)])
    assert res.exit_code == 2 and needle in res.output and "Traceback" not in res.output, res.output
    assert not out.exists()


def test_a_planner_without_a_belief_shows_its_plan_its_track_and_its_cap():
    plan = np.zeros((40, 2), np.float32)
    info = {"planned_xy": plan, "ped_tracked": True, "ped_track_xy": np.array([11.0, -2.5]), "speed_cap_mps": 5.0}
    o = animation.agent_overlay(None, info, None)
    np.testing.assert_array_equal(o.particles_xy, [[11.0, -2.5]])
    assert o.belief is None and o.caption == "speed cap 5.0 m/s" and o.plan_xy is plan
    o = animation.agent_overlay(None, {**info, "ped_tracked": False, "speed_cap_mps": animation.NO_CAP_MPS}, None)
    assert o.particles_xy is None and o.caption is None  # nothing seen, no rule (the reactive agent)
    assert animation.agent_overlay(None, {"action_norm": np.zeros(2), "lstm_h": np.zeros(4)}, None) is None  # PPO


def test_run_replays_a_suite_episode_in_the_world_it_drew(tmp_path):
    from aifdrive.world import suite

    out = tmp_path / "suite"
    args = ["run", "--agent", "rule_based", "--suite", "varied", "--split", "test", "--mode", "none", "--seed", "7",
            "-p", "max_steps=6", *TINY["rule_based"], "--no-gif", "--no-page", "--out", str(out)]  # fmt: skip
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    cfg = json.loads((out / "config.json").read_text())
    drawn = suite.episode_world("varied", "test", 7, "none", {"max_steps": 6})
    assert cfg["suite"] == "varied" and cfg["split"] == "test"
    assert cfg["world"]["occ_length_m"] == pytest.approx(drawn.occ_length_m) != 10.0
    rows = trace.read_trace_csv(out / "trace.csv")
    assert rows[0]["ego_vx_mps"] == pytest.approx(drawn.ego_vx0_mps, abs=1e-5)  # the drawn start speed
