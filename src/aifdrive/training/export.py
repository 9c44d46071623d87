"""The trained torch actor -> ``policy.npz`` for the JAX agent (``ppo_lstm.make``), and the check that
both give the same actions over an episode."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import torch as th

from aifdrive import io as aio
from aifdrive.agents import ppo_lstm
from aifdrive.world import scenario
from aifdrive.world.gym_env import denormalize_action
from aifdrive.world.params import make_params


def actor_arrays(policy) -> dict:
    """The actor of a ``RecurrentActorCriticPolicy`` as NumPy arrays (layout of ``ppo_lstm.PolicyParams``)."""
    lstm = policy.lstm_actor
    if lstm.num_layers != 1 or lstm.bidirectional or getattr(lstm, "proj_size", 0):
        raise ValueError("the JAX port supports one unidirectional LSTM layer without projection")
    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, th.nn.Linear)]
    acts = {type(m).__name__ for m in policy.mlp_extractor.policy_net if not isinstance(m, th.nn.Linear)}
    activation = {"Tanh": "tanh", "ReLU": "relu"}[acts.pop()] if acts else "tanh"
    g = lambda t: t.detach().cpu().numpy().astype(np.float32)  # noqa: E731
    out = {
        "obs_offset": ppo_lstm.OBS_OFFSET, "obs_scale": ppo_lstm.OBS_SCALE,
        "lstm_w_ih": g(lstm.weight_ih_l0), "lstm_w_hh": g(lstm.weight_hh_l0),
        "lstm_b_ih": g(lstm.bias_ih_l0), "lstm_b_hh": g(lstm.bias_hh_l0),
        "mlp_n_layers": np.array(len(linears)), "activation": np.array(activation),
        "action_w": g(policy.action_net.weight), "action_b": g(policy.action_net.bias),
        "log_std": g(policy.log_std),  # not used by the deterministic port; kept for reference
    }  # fmt: skip
    for i, lin in enumerate(linears):
        out[f"mlp_w{i}"], out[f"mlp_b{i}"] = g(lin.weight), g(lin.bias)
    return out


def export_policy(model, path: Path) -> Path:
    """Write the actor to ``path`` (npz) atomically."""
    arrays = actor_arrays(model.policy)
    return aio.atomic_write(Path(path), lambda p: np.savez(p, **arrays), suffix=".npz")


def torch_actions(model, scaled_obs_seq: np.ndarray) -> np.ndarray:
    """The torch policy's deterministic means (T, 2), unclipped, over one episode's scaled obs (T, 10)."""
    policy = model.policy
    h = th.zeros(policy.lstm_hidden_state_shape)
    state = (h, h.clone())
    means = []
    with th.no_grad():
        for t, o in enumerate(scaled_obs_seq):
            dist, state = policy.get_distribution(th.as_tensor(o[None], dtype=th.float32), state,
                                                  th.tensor([1.0 if t == 0 else 0.0]))  # fmt: skip
            means.append(dist.distribution.mean.numpy()[0])
    return np.array(means)


def jax_actions(checkpoint_dir: Path, obs_seq: np.ndarray) -> np.ndarray:
    """The JAX port's means (T, 2), unclipped, over raw world obs (T, 10), from zero LSTM state."""
    p, activation = ppo_lstm.load_policy(checkpoint_dir)
    hidden = p.lstm_w_hh.shape[1]
    s0 = ppo_lstm.LSTMState(jnp.zeros(hidden), jnp.zeros(hidden))

    def body(s, o):
        mean, s = ppo_lstm.policy_step(p, s, o, activation)
        return s, mean

    return np.asarray(jax.lax.scan(body, s0, jnp.asarray(obs_seq, jnp.float32))[1])


def episode_obs(model, mode: str = "random", seed: int = 0, max_steps: int = 150) -> np.ndarray:
    """Raw world obs (T, 10) of one episode driven by the torch policy (deterministic)."""
    params = make_params(mode)
    reset, step = jax.jit(scenario.reset), jax.jit(scenario.step)
    key = jax.random.PRNGKey(seed)
    key, k = jax.random.split(key)
    obs, state = reset(k, params)
    lstm, start, seq = None, np.array([True]), []
    for _ in range(max_steps):
        seq.append(np.asarray(obs))
        a, lstm = model.predict(ppo_lstm.scale_obs(np.asarray(obs))[None], state=lstm, episode_start=start,
                                deterministic=True)  # fmt: skip
        start = np.array([False])
        key, k = jax.random.split(key)
        obs, state, _, term, trunc, _ = step(k, state, denormalize_action(jnp.asarray(a[0]), params), params)
        if bool(term) or bool(trunc):
            break
    return np.array(seq)


def parity_max_abs_diff(model, checkpoint_dir: Path, mode: str = "random", seed: int = 0) -> float:
    """Largest |torch mean - JAX mean| over one episode driven by the torch policy: the port's check."""
    obs_seq = episode_obs(model, mode=mode, seed=seed)
    torch_mean = torch_actions(model, ppo_lstm.scale_obs(obs_seq))
    return float(np.max(np.abs(torch_mean - jax_actions(checkpoint_dir, obs_seq))))
