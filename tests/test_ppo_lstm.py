"""PPO-LSTM baseline: reward terms, the pure-JAX port of the shipped actor (parity with torch), training smoke."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.agents import ppo_lstm
from aifdrive.world import scenario
from aifdrive.world.params import make_params

SHIPPED = ppo_lstm.DEFAULT_CHECKPOINT_DIR


@pytest.fixture(scope="module")
def agent():
    """The shipped policy, made once so its jitted act / rollouts compile once for the module."""
    return ppo_lstm.make(make_params("random"))


def _obs_sequence(agent, mode="hesitant", seed=3, steps=60):
    """Raw world obs (T, 10) of one episode driven by ``agent`` (JAX path only)."""
    params = make_params(mode)
    key = jax.random.PRNGKey(seed)
    key, k = jax.random.split(key)
    obs, s = scenario.reset(k, params)
    state = agent.init(key, agent.params)
    act = jax.jit(agent.act)
    seq = []
    for _ in range(steps):
        seq.append(np.asarray(obs))
        a, state, _ = act(key, state, obs, agent.params)
        key, k = jax.random.split(key)
        obs, s, _, term, trunc, _ = scenario.step(k, s, a, params)
        if bool(term | trunc):
            break
    return np.array(seq)


def test_module_imports_without_torch():
    code = ("import sys; sys.modules['torch'] = None; sys.modules['sb3_contrib'] = None; "
            "import aifdrive.agents.ppo_lstm as m; assert 'torch' not in [k for k, v in sys.modules.items() if v]")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_reward_terms_are_named_and_add_up():
    cfg = ppo_lstm.RewardConfig()
    t = ppo_lstm.reward_terms(0.0, 1.0, True, False, False, np.array([1.0, 0.0]), np.array([0.0, 0.0]), cfg, 0.1)
    assert set(t) == {"progress", "collision", "goal", "time", "accel", "jerk", "timeout"}
    assert float(t["progress"]) == pytest.approx(cfg.progress_per_m)
    assert float(t["collision"]) == pytest.approx(-cfg.collision_penalty)
    assert float(t["goal"]) == 0.0
    assert float(t["time"]) == pytest.approx(-cfg.time_penalty_per_s * 0.1)
    assert float(t["accel"]) == pytest.approx(-cfg.accel_penalty)
    assert float(t["jerk"]) == pytest.approx(-cfg.jerk_penalty)
    assert float(t["timeout"]) == 0.0
    timed_out = ppo_lstm.reward_terms(0.0, 0.0, False, False, True, np.zeros(2), np.zeros(2), cfg, 0.1)
    assert float(timed_out["timeout"]) == pytest.approx(-cfg.timeout_penalty)


def test_shipped_policy_acts_deterministically_within_limits(agent):
    params = agent.params.env
    obs, _ = scenario.reset(jax.random.PRNGKey(0), params)
    s0 = agent.init(jax.random.PRNGKey(1), agent.params)
    a1, s1, info = agent.act(jax.random.PRNGKey(2), s0, obs, agent.params)
    a2, s2, _ = agent.act(jax.random.PRNGKey(99), s0, obs, agent.params)  # the key is ignored
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(s1.h, s2.h)
    assert a1.shape == (2,) and info["action_norm"].shape == (2,)
    assert params.ego_accel_lon_min_mps2 <= float(a1[0]) <= params.ego_accel_lon_max_mps2
    assert abs(float(a1[1])) <= params.ego_accel_lat_max_mps2


def test_lstm_state_resets_at_episode_start(agent):
    s0 = agent.init(jax.random.PRNGKey(0), agent.params)
    assert not np.any(np.asarray(s0.h)) and not np.any(np.asarray(s0.c))
    seq = _obs_sequence(agent, steps=30)

    def run(state):
        out = []
        for o in seq:
            a, state, _ = agent.act(None, state, jnp.asarray(o), agent.params)
            out.append(np.asarray(a))
        return np.array(out), state

    first, s_end = run(s0)
    assert np.any(np.asarray(s_end.h))  # the memory did change during the episode
    again, _ = run(agent.init(jax.random.PRNGKey(5), agent.params))
    np.testing.assert_array_equal(first, again)


def test_jax_evaluation_summary_has_per_mode_and_pooled_rows(agent):
    res = ppo_lstm.evaluate(agent, modes=("hesitant", "sudden_stop"), episodes_per_mode=4)
    assert set(res) == {"hesitant", "sudden_stop", "all"}
    assert res["all"]["episodes"] == 8
    assert 0.0 <= res["all"]["collision_rate"] <= 1.0
    assert res["all"]["collision_rate"] + res["all"]["pass_rate"] + res["all"]["timeout_rate"] == pytest.approx(1.0)
    # the shipped policy drives to the goal: it does not stop in front of a pedestrian standing in the lane
    assert res["sudden_stop"]["timeout_rate"] == 0.0 and res["all"]["pass_rate"] >= 0.75


# ------------------------------------------------------------------------------------ torch side

torch_only = pytest.mark.usefixtures("_torch")


@pytest.fixture
def _torch():
    pytest.importorskip("torch")
    pytest.importorskip("sb3_contrib")


@torch_only
def test_shipped_port_matches_torch_policy_over_an_episode():
    from sb3_contrib import RecurrentPPO

    from aifdrive.agents import ppo_training

    model = RecurrentPPO.load(SHIPPED / "model.zip", device="cpu")
    for mode, seed in (("hesitant", 0), ("sudden_appearance", 1)):
        obs_seq = ppo_training.episode_obs(model, mode=mode, seed=seed)
        assert len(obs_seq) > 10
        torch_mean = ppo_training.torch_actions(model, ppo_lstm.scale_obs(obs_seq))
        np.testing.assert_allclose(ppo_training.jax_actions(SHIPPED, obs_seq), torch_mean, atol=1e-5)
        # and the Agent's own act(): clipped mean, as sb3's deterministic predict gives
        agent = ppo_lstm.make(make_params(mode))
        state = agent.init(None, agent.params)
        lstm, start = None, np.array([True])
        for o in obs_seq:
            _, state, info = agent.act(None, state, jnp.asarray(o), agent.params)
            a_torch, lstm = model.predict(ppo_lstm.scale_obs(o)[None], state=lstm, episode_start=start, deterministic=True)
            start = np.array([False])
            np.testing.assert_allclose(np.asarray(info["action_norm"]), a_torch[0], atol=1e-5)


@torch_only
def test_export_of_a_fresh_policy_matches_torch(tmp_path):
    """Parity independent of the shipped weights: a random (non-trivial) initialisation, two MLP layers."""
    import torch as th
    from sb3_contrib import RecurrentPPO

    from aifdrive.agents import ppo_training

    venv = ppo_training.JaxVecEnv(2, make_params("random"), ppo_lstm.RewardConfig(), seed=0)
    model = RecurrentPPO("MlpLstmPolicy", venv, n_steps=16, batch_size=32, seed=1, device="cpu",
                         policy_kwargs={"lstm_hidden_size": 16, "net_arch": {"pi": [32, 16], "vf": [16]}})  # fmt: skip
    with th.no_grad():  # biases are zero after sb3's init; make them count
        for p in model.policy.parameters():
            p.add_(0.1 * th.randn_like(p))
    ppo_training.export_policy(model, tmp_path / ppo_lstm.POLICY_FILE)
    obs_seq = ppo_training.episode_obs(model, mode="deceptive_accelerating", seed=2, max_steps=60)
    torch_mean = ppo_training.torch_actions(model, ppo_lstm.scale_obs(obs_seq))
    np.testing.assert_allclose(ppo_training.jax_actions(tmp_path, obs_seq), torch_mean, atol=1e-5)


@torch_only
def test_jax_vec_env_auto_resets_and_accounts_reward_terms():
    from aifdrive.agents import ppo_training

    cfg = ppo_lstm.RewardConfig()
    venv = ppo_training.JaxVecEnv(2, make_params("none"), cfg, seed=0)  # empty road: deterministic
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
def test_gym_and_jax_backends_give_the_same_reward():
    from aifdrive.agents import ppo_training

    cfg = ppo_lstm.RewardConfig()
    env = ppo_training._EpisodeTerms(ppo_lstm.make_gym_env("none", cfg))
    env.reset(seed=0)
    venv = ppo_training.JaxVecEnv(1, make_params("none"), cfg, seed=0)
    venv.reset()
    actions = [np.array([a, 0.3 * np.sin(t)], np.float32) for t, a in enumerate(np.linspace(1.0, 0.2, 150))]
    for a in actions:
        o_gym, r_gym, term, trunc, info = env.step(a)
        o_jax, r_jax, done, infos = venv.step(a[None])
        assert r_gym == pytest.approx(float(r_jax[0]), abs=1e-5)
        if term or trunc:
            assert done[0]
            np.testing.assert_allclose(o_gym, infos[0]["terminal_observation"], atol=1e-5)
            break
        np.testing.assert_allclose(o_gym, o_jax[0], atol=1e-5)


@torch_only
@pytest.mark.parametrize("backend", ["jax", pytest.param("gym", marks=pytest.mark.slow)])
def test_training_smoke_writes_model_config_and_curve(tmp_path, backend):
    from aifdrive.agents import ppo_training

    hp = {"n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 1}
    out = ppo_training.train(256, seed=0, out_dir=tmp_path, hyperparams=hp, backend=backend,
                             eval_episodes_per_mode=0, progress_bar=False)  # fmt: skip
    for name in ("model.zip", "policy.npz", "config.json", "curve.csv", "curve.png"):
        assert (out / name).is_file(), name
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["seed"] == 0 and cfg["timesteps"] == 256 and cfg["backend"] == backend
    assert cfg["hyperparams"]["n_steps"] == 64 and cfg["reward"] == ppo_lstm.RewardConfig().to_dict()
    assert cfg["parity_max_abs_diff"] < 1e-5
    assert {"torch", "jax", "sb3_contrib"} <= set(cfg["versions"])
    rows = (out / "curve.csv").read_text().splitlines()
    assert rows[0].startswith("timesteps,") and len(rows) >= 2
    assert ppo_lstm.make(make_params("random"), checkpoint_dir=out).name == "ppo_lstm"
