"""PPO-LSTM inference: loading the shipped policy, the JAX agent's act, and its parity with torch."""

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
    """The shipped policy, made once so its jitted act compiles once for the module."""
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


def test_module_imports_without_torch_typer_or_training():
    code = ("import sys; sys.modules['torch'] = None; sys.modules['sb3_contrib'] = None; sys.modules['typer'] = None; "
            "import aifdrive.agents.ppo_lstm; loaded = [k for k, v in sys.modules.items() if v]; "
            "assert not [k for k in loaded if k.split('.')[0] in ('torch', 'typer', 'stable_baselines3')], loaded; "
            "assert not [k for k in loaded if k.startswith(('aifdrive.training', 'aifdrive.evaluation'))], loaded")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_load_policy_reads_the_shipped_actor():
    p, activation = ppo_lstm.load_policy(SHIPPED)
    hidden = p.lstm_w_hh.shape[1]
    assert activation in ppo_lstm.ACTIVATIONS
    assert p.lstm_w_ih.shape == (4 * hidden, 10) and p.lstm_b.shape == (4 * hidden,)
    assert p.action_w.shape == (2, p.mlp_w[-1].shape[0]) and p.action_b.shape == (2,)
    np.testing.assert_array_equal(p.obs_offset, ppo_lstm.OBS_OFFSET)
    np.testing.assert_array_equal(p.obs_scale, ppo_lstm.OBS_SCALE)


def test_load_policy_names_the_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="policy.npz"):
        ppo_lstm.load_policy(tmp_path)


def test_shipped_policy_acts_deterministically_within_limits(agent):
    params = agent.params.env
    obs, _ = scenario.reset(jax.random.PRNGKey(0), params)
    s0 = agent.init(jax.random.PRNGKey(1), agent.params)
    a1, s1, info = agent.act(jax.random.PRNGKey(2), s0, obs, agent.params)
    a2, s2, _ = agent.act(jax.random.PRNGKey(99), s0, obs, agent.params)  # the key is ignored
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(s1.h, s2.h)
    assert a1.shape == (2,) and info["action_norm"].shape == (2,) and info["lstm_h"].shape == s1.h.shape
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


@pytest.fixture(scope="module")
def torch_model():
    """The shipped sb3 model (skips without torch / sb3-contrib)."""
    pytest.importorskip("torch")
    sb3_contrib = pytest.importorskip("sb3_contrib")
    return sb3_contrib.RecurrentPPO.load(SHIPPED / "model.zip", device="cpu")


@pytest.mark.parametrize(("mode", "seed"), [("hesitant", 0), ("sudden_appearance", 1)])
def test_shipped_port_matches_torch_policy_over_an_episode(torch_model, mode, seed):
    from aifdrive.training import export

    model = torch_model
    obs_seq = export.episode_obs(model, mode=mode, seed=seed)
    assert len(obs_seq) > 10
    torch_mean = export.torch_actions(model, ppo_lstm.scale_obs(obs_seq))
    np.testing.assert_allclose(export.jax_actions(SHIPPED, obs_seq), torch_mean, atol=1e-5)
    # and the Agent's own act(): clipped mean, as sb3's deterministic predict gives
    agent = ppo_lstm.make(make_params(mode))
    state = agent.init(None, agent.params)
    lstm, start = None, np.array([True])
    for o in obs_seq:
        _, state, info = agent.act(None, state, jnp.asarray(o), agent.params)
        a_torch, lstm = model.predict(ppo_lstm.scale_obs(o)[None], state=lstm, episode_start=start, deterministic=True)
        start = np.array([False])
        np.testing.assert_allclose(np.asarray(info["action_norm"]), a_torch[0], atol=1e-5)
