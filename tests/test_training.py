"""PPO-LSTM training: the reward terms, the training envs, the export to the JAX port, a tiny training
run, and eval.json from the evaluation harness."""

import json
import subprocess
import sys
from typing import NamedTuple

import numpy as np
import pytest

from aifdrive.agents import ppo_lstm
from aifdrive.training import checkpoint_eval
from aifdrive.training import reward as reward_lib
from aifdrive.training.reward import PreferenceReward, RewardConfig, make_reward, reward_terms, total_reward
from aifdrive.world.params import make_params

torch_only = pytest.mark.usefixtures("_torch")


@pytest.fixture
def _torch():
    pytest.importorskip("torch")
    pytest.importorskip("sb3_contrib")


def test_reward_and_eval_modules_import_without_torch():
    code = ("import sys; sys.modules['torch'] = None; sys.modules['sb3_contrib'] = None; "
            "import aifdrive.training.reward, aifdrive.training.checkpoint_eval")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_reward_terms_are_named_and_add_up():
    cfg = RewardConfig()
    t = reward_terms(0.0, 1.0, True, False, False, np.array([1.0, 0.0]), np.array([0.0, 0.0]), cfg, 0.1)
    assert set(t) == {"progress", "collision", "goal", "time", "accel", "jerk", "timeout"}
    assert float(t["progress"]) == pytest.approx(cfg.progress_per_m)
    assert float(t["collision"]) == pytest.approx(-cfg.collision_penalty)
    assert float(t["goal"]) == 0.0
    assert float(t["time"]) == pytest.approx(-cfg.time_penalty_per_s * 0.1)
    assert float(t["accel"]) == pytest.approx(-cfg.accel_penalty)
    assert float(t["jerk"]) == pytest.approx(-cfg.jerk_penalty)
    assert float(t["timeout"]) == 0.0
    assert float(total_reward(t)) == pytest.approx(sum(float(v) for v in t.values()))
    timed_out = reward_terms(0.0, 0.0, False, False, True, np.zeros(2), np.zeros(2), cfg, 0.1)
    assert float(timed_out["timeout"]) == pytest.approx(-cfg.timeout_penalty)


class _Step(NamedTuple):  # the EnvState fields a reward reads
    ego_xy_m: np.ndarray
    ego_v_mps: np.ndarray = np.zeros(2)
    ego_a_mps2: np.ndarray = np.zeros(2)
    step: int = 0
    collided: bool = False
    reached_goal: bool = False


def _nats(prev_x_m, xy, v, a, collided=False, step=1, cfg=PreferenceReward()):
    env = make_params("none")
    terms = reward_lib.step_reward_terms(cfg, _Step(np.array([prev_x_m, 0.0])), _Step(np.array(xy, float),
                                         np.array(v, float), np.array(a, float), step, collided), False,
                                         np.zeros(2), np.zeros(2), env)  # fmt: skip
    return {k: -float(v) / cfg.reward_per_nat for k, v in terms.items()}


def test_shared_preference_reward_is_the_planners_log_preferences_on_a_step():
    # 8 m/s, 1 m left of the lane centre, braking 3 m/s^2 and 1.5 m/s^2 sideways (one std each)
    t = _nats(0.0, [0.8, 1.0], [8.0, 0.0], [-3.0, 1.5])
    assert t["progress"] == pytest.approx(0.5 * (2 / 3) ** 2 + 10.0 * 0.2, rel=1e-5)  # speed + 0.2 m behind
    assert t["lane"] == pytest.approx(0.5) and t["edges"] == 0.0 and t["comfort"] == pytest.approx(1.0)
    assert 0.0 <= t["collision"] < 1e-30  # -log P_d(o_c = 0)
    # past the goal line nothing is behind: only the speed term
    assert _nats(39.5, [40.2, 0.0], [7.0, 0.0], [0.0, 0.0])["progress"] == pytest.approx(0.5, rel=1e-5)


def test_a_collision_charges_the_absorbing_state_to_the_step_limit():
    # at the kerb (footprint touching the right edge), 5 m/s, collided at step 40 of 150
    t = _nats(10.0, [10.5, -0.75], [5.0, 0.0], [0.0, 0.0], collided=True, step=40)
    assert t["edges"] == pytest.approx(10.0) and t["lane"] == pytest.approx(0.28125)
    assert t["progress"] == pytest.approx(0.5 * (5 / 3) ** 2 + 5.0, rel=1e-5)
    standing = 100.0 + 0.5 * (10 / 3) ** 2 + 10.0 * 1.0 + 0.28125 + 10.0  # per step left, standing collided
    assert t["collision"] == pytest.approx(100.0 + 110 * standing, rel=1e-5)
    softer = make_reward(collision_log_prob=-50.0)
    assert _nats(10.0, [10.5, -0.75], [5.0, 0.0], [0.0, 0.0], True, 40, softer)["collision"] == pytest.approx(
        50.0 + 110 * (standing - 50.0), rel=1e-5)


def test_make_reward_names_the_configurations_and_their_knobs():
    assert make_reward("legacy", collision_penalty=20).collision_penalty == 20.0
    assert reward_lib.collision_knob(make_reward("legacy").to_dict()) == ("collision_penalty", 10.0)
    assert reward_lib.collision_knob(make_reward(collision_log_prob=-30).to_dict()) == ("collision_log_prob", -30.0)
    for kw, needle in [({"name": "nope"}, "--reward"), ({"collision_penalty": 5.0}, "--collision-penalty"),
                       ({"name": "legacy", "collision_log_prob": -5.0}, "--collision-log-prob"),
                       ({"name": "legacy", "collision_penalty": -1.0}, "--collision-penalty"),
                       ({"collision_log_prob": 1.0}, "collision_log_prob")]:  # fmt: skip
        with pytest.raises(ValueError, match=needle):
            make_reward(**kw)


def test_reward_terms_broadcast_over_a_batch():
    t = reward_terms(np.zeros(3), np.arange(3.0), np.array([False, True, False]), np.zeros(3, bool),
                     np.zeros(3, bool), np.ones((3, 2)), np.zeros((3, 2)), RewardConfig(), 0.1)  # fmt: skip
    assert all(np.shape(v) == (3,) for v in t.values())
    np.testing.assert_allclose(t["collision"], [0.0, -RewardConfig().collision_penalty, 0.0])


# ---- eval.json: the harness's evaluation of a checkpoint folder -----------------------------------


def _checkpoint(tmp_path, name, **replace):
    """A checkpoint folder holding the shipped policy.npz with some arrays replaced."""
    folder = tmp_path / name
    folder.mkdir()
    with np.load(ppo_lstm.DEFAULT_CHECKPOINT_DIR / ppo_lstm.POLICY_FILE) as z:
        np.savez(folder / ppo_lstm.POLICY_FILE, **{**dict(z), **replace})
    return folder


def test_eval_json_is_the_harness_summary_of_that_checkpoint(tmp_path):
    shipped = _checkpoint(tmp_path, "shipped")
    doc = checkpoint_eval.write_eval_json(shipped, tmp_path / "run", 2, 1000, workers=0, batch_size=2, progress=False)
    assert json.loads((shipped / checkpoint_eval.EVAL_FILE).read_text()) == json.loads(json.dumps(doc))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["overrides"] == {"checkpoint_dir": str(shipped.resolve())}  # outside the package: absolute
    assert json.loads(json.dumps(doc["by_mode"])) == summary["by_mode"]
    assert (doc["episodes_per_mode"], doc["seed"]) == (2, 1000)
    assert doc["by_mode"]["all"]["n_episodes"] == 10
    # the override reaches the agent: an actor at full throttle (mean +5 -> clipped to +1) never times out,
    # one that always brakes (-5 -> -1) never arrives
    w = np.load(shipped / ppo_lstm.POLICY_FILE)["action_w"]
    ends = {}
    for name, a_lon in [("throttle", 5.0), ("braking", -5.0)]:
        folder = _checkpoint(tmp_path, name, action_w=np.zeros_like(w), action_b=np.array([a_lon, 0.0], np.float32))
        ends[name] = checkpoint_eval.write_eval_json(folder, tmp_path / f"run_{name}", 2, 1000, workers=0, batch_size=2,
                                                     progress=False)["by_mode"]["all"]  # fmt: skip
    assert ends["throttle"]["n_timed_out"] == 0 and ends["throttle"]["n_reached_goal"] > 0
    assert ends["braking"]["n_reached_goal"] == 0 and ends["braking"]["n_timed_out"] == 10


# ---- training envs (sb3) -------------------------------------------------------------------------


@torch_only
def test_jax_vec_env_auto_resets_and_accounts_reward_terms():
    from aifdrive.training.envs import JaxVecEnv

    cfg = RewardConfig()
    venv = JaxVecEnv(2, make_params("none"), cfg, seed=0)  # empty road: deterministic
    obs = venv.reset()
    np.testing.assert_allclose(obs[:, 0], ppo_lstm.scale_obs(np.full(10, -25.0))[0], atol=1e-6)
    total, done_info = 0.0, None
    for _ in range(150):
        obs, r, done, infos = venv.step(np.tile([1.0, 0.0], (2, 1)).astype(np.float32))
        total += float(r[0])
        if done[0]:
            done_info = infos[0]
            break
    assert done_info is not None and done_info["reached_goal"] and not done_info["collided"]
    assert done_info["episode"]["r"] == pytest.approx(total, abs=1e-4)
    assert sum(done_info["episode_terms"].values()) == pytest.approx(total, abs=1e-4)
    assert done_info["episode_terms"]["goal"] == pytest.approx(cfg.goal_bonus)
    assert done_info["episode_terms"]["progress"] == pytest.approx(cfg.progress_per_m * 65.0, abs=cfg.progress_per_m * 2.5)
    assert obs[0, 0] == pytest.approx(ppo_lstm.scale_obs(np.full(10, -25.0))[0])  # auto-reset to the start
    assert done_info["terminal_observation"][0] > obs[0, 0]


@torch_only
@pytest.mark.parametrize("cfg", [RewardConfig(), PreferenceReward()], ids=["legacy", "shared_preferences"])
def test_gym_and_jax_backends_give_the_same_reward(cfg):
    from aifdrive.training.envs import EpisodeTerms, JaxVecEnv, make_gym_env

    env = EpisodeTerms(make_gym_env("none", cfg))
    env.reset(seed=0)
    venv = JaxVecEnv(1, make_params("none"), cfg, seed=0)
    venv.reset()
    actions = [np.array([a, 0.3 * np.sin(t)], np.float32) for t, a in enumerate(np.linspace(1.0, 0.2, 150))]
    for a in actions:
        o_gym, r_gym, term, trunc, info = env.step(a)
        o_jax, r_jax, done, infos = venv.step(a[None])
        assert r_gym == pytest.approx(float(r_jax[0]), abs=1e-5)
        assert r_gym == pytest.approx(sum(info["reward_terms"].values()))
        if term or trunc:
            assert done[0] and info["episode_terms"] == pytest.approx(infos[0]["episode_terms"], abs=1e-4)
            np.testing.assert_allclose(o_gym, infos[0]["terminal_observation"], atol=1e-5)
            break
        np.testing.assert_allclose(o_gym, o_jax[0], atol=1e-5)
    else:
        pytest.fail("the episode did not end")


def test_make_vec_env_names_the_backends():
    pytest.importorskip("stable_baselines3")
    from aifdrive.training.envs import make_vec_env

    with pytest.raises(ValueError, match="'jax' or 'gym'"):
        make_vec_env("numpy", 1, "none", RewardConfig(), 0)


# ---- export and training (torch) ----------------------------------------------------------------


@torch_only
def test_export_of_a_fresh_policy_matches_torch(tmp_path):
    """Parity independent of the shipped weights: a random (non-trivial) initialisation, two MLP layers."""
    import torch as th
    from sb3_contrib import RecurrentPPO

    from aifdrive.training import export
    from aifdrive.training.envs import JaxVecEnv

    venv = JaxVecEnv(2, make_params("random"), RewardConfig(), seed=0)
    model = RecurrentPPO("MlpLstmPolicy", venv, n_steps=16, batch_size=32, seed=1, device="cpu",
                         policy_kwargs={"lstm_hidden_size": 16, "net_arch": {"pi": [32, 16], "vf": [16]}})  # fmt: skip
    with th.no_grad():  # biases are zero after sb3's init; make them count
        for p in model.policy.parameters():
            p.add_(0.1 * th.randn_like(p))
    export.export_policy(model, tmp_path / ppo_lstm.POLICY_FILE)
    p, _ = ppo_lstm.load_policy(tmp_path)
    assert len(p.mlp_w) == 2 and p.lstm_w_hh.shape == (64, 16)
    obs_seq = export.episode_obs(model, mode="deceptive_accelerating", seed=2, max_steps=60)
    torch_mean = export.torch_actions(model, ppo_lstm.scale_obs(obs_seq))
    np.testing.assert_allclose(export.jax_actions(tmp_path, obs_seq), torch_mean, atol=1e-5)


@torch_only
@pytest.mark.parametrize("backend", ["jax", pytest.param("gym", marks=pytest.mark.slow)])
def test_training_smoke_writes_model_config_curve_and_eval(tmp_path, backend):
    from aifdrive.training import train

    stale = tmp_path / "eval" / "manifest.json"  # an earlier training's harness run in the same folder
    stale.parent.mkdir()
    stale.write_text(json.dumps({"config": {"agent": "ppo_lstm", "seed": 7}}))
    hp = {"n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 1}
    out = train.train(256, seed=0, out_dir=tmp_path, hyperparams=hp, backend=backend, eval_episodes_per_mode=1,
                      eval_workers=0, progress_bar=False)  # fmt: skip
    for name in ("model.zip", "policy.npz", "config.json", "curve.csv", "curve.png", "eval.json", "eval/summary.json"):
        assert (out / name).is_file(), name
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["seed"] == 0 and cfg["timesteps"] == 256 and cfg["backend"] == backend
    assert cfg["hyperparams"]["n_steps"] == 64 and cfg["reward"] == make_reward().to_dict()
    assert cfg["reward_name"] == "shared_preferences" and "--collision-log-prob -100" in cfg["command"]
    assert cfg["parity_max_abs_diff"] < 1e-5
    assert {"torch", "jax", "sb3_contrib"} <= set(cfg["versions"]) and "git_revision" in cfg
    evaluation = json.loads((out / "eval.json").read_text())
    assert (evaluation["episodes_per_mode"], evaluation["seed"]) == (1, train.EVAL_SEED_OFFSET)
    assert cfg["eval_pooled"] == evaluation["by_mode"]["all"] and cfg["eval_pooled"]["n_episodes"] == 5
    rows = (out / "curve.csv").read_text().splitlines()
    assert rows[0] == ",".join(train.curve_fields(make_reward())) and "term_lane" in rows[0] and len(rows) >= 2
