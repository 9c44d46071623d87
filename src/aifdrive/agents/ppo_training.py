"""Training of the PPO-LSTM baseline with sb3-contrib's RecurrentPPO (torch; the ``rl`` extra).

``train(timesteps, seed, out_dir)`` writes into ``out_dir``: ``model.zip`` (sb3), ``policy.npz`` (the
actor for the JAX port, ``ppo_lstm.make``), ``curve.csv`` + ``curve.png`` (learning curve, one row per
rollout), ``eval.json`` (the exported JAX policy, deterministic, per behaviour mode) and, last,
``config.json`` (hyperparameters, reward terms, seed, timesteps, wall time, versions). Every file is
written to a temporary name and renamed, so a crash never leaves a half-written checkpoint.

Two interchangeable training envs, both the world's ``scenario.reset/step`` with the same reward
(``ppo_lstm.reward_terms``) and observation scaling:
* ``backend="jax"`` (default): ``JaxVecEnv``, all envs stepped (and auto-reset) in one jitted vmap call:
  ~11,000 env steps/s on one shared CPU core against ~430 for the Gymnasium class (a jit dispatch and
  host transfers per env step), which would otherwise be the training bottleneck (PPO itself: ~1,000/s).
* ``backend="gym"``: the registered Gymnasium env (``ppo_lstm.make_gym_env``) in a DummyVecEnv.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from aifdrive.agents import ppo_lstm
from aifdrive.agents.ppo_lstm import RewardConfig, reward_terms, scale_obs
from aifdrive.world import scenario
from aifdrive.world.gym_env import denormalize_action
from aifdrive.world.params import EnvParams, make_params

# Why these values (rl-baselines3-zoo's ppo_lstm settings for small continuous tasks, adapted):
# - n_envs 16 x n_steps 128 = 2048 steps per rollout (~40 episodes of ~50 steps): enough episodes per
#   update to see the rare, mode-dependent collisions; 128 steps covers a whole episode for BPTT.
# - batch_size 1024 (2 minibatches), n_epochs 5: few, large minibatches because on one core the cost
#   is per minibatch (RecurrentPPO pads sequences); measured ~1300 steps/s vs ~250 with 256 x 10.
# - lr 3e-4, clip 0.2, gae_lambda 0.95, max_grad_norm 0.5, vf_coef 0.5: PPO defaults.
# - gamma 0.99: an episode is 40-150 steps; the horizon 1/(1-gamma) = 100 steps spans it.
# - gSDE (use_sde, noise redrawn every 8 steps = 0.8 s), log_std_init -0.5 (~0.4 action std at the
#   start), ent_coef 1e-3: exploration held for 0.8 s moves the car laterally by metres, where per-step
#   white noise on a double integrator averages out; a first 1M-step run with Gaussian noise (std 0.6)
#   never found the swerve around a pedestrian standing in the lane (sudden stop, turning back: 84-94%
#   timeouts). The deterministic action is the mean either way, so the JAX port does not change.
# - LSTM 64, actor/critic MLP [64] with tanh, separate critic LSTM (sb3-contrib defaults except sizes):
#   a 10-entry observation needs no 256-unit LSTM, and a small actor keeps policy.npz tiny.
HYPERPARAMS = {
    "n_envs": 16,
    "n_steps": 128,
    "batch_size": 1024,
    "n_epochs": 5,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "ent_coef": 1e-3,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
    "use_sde": True,
    "sde_sample_freq": 8,
    "policy_kwargs": {
        "lstm_hidden_size": 64,
        "n_lstm_layers": 1,
        "shared_lstm": False,
        "enable_critic_lstm": True,
        "net_arch": {"pi": [64], "vf": [64]},
        "activation_fn": "tanh",
        "log_std_init": -0.5,
        "ortho_init": True,
    },
}
_ACTIVATION_FNS = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU}

CURVE_FIELDS = ("timesteps", "wall_s", "episodes", "ep_return_mean", "collision_rate", "pass_rate",
                "timeout_rate", "ep_len_mean", "pass_time_s_mean", "collision_rate_last500",
                "pass_rate_last500", "term_progress", "term_collision", "term_goal", "term_time",
                "term_accel", "term_jerk", "term_timeout")  # fmt: skip


# ------------------------------------------------------------------------------------------- envs


def _reset_one(key, env_params: EnvParams):
    obs, state = scenario.reset(key, env_params)
    return scale_obs(obs), state


def _step_one(key, state, prev_action, action, env_params: EnvParams, cfg: RewardConfig):
    """One env step with auto-reset: (outputs dict, next state, next previous action)."""
    k_step, k_reset = jax.random.split(key)
    a = jnp.clip(action, -1.0, 1.0)
    obs, new, _, term, trunc, info = scenario.step(k_step, state, denormalize_action(a, env_params), env_params)
    terms = reward_terms(state.ego_xy_m[0], new.ego_xy_m[0], new.collided, new.reached_goal, trunc, a, prev_action,
                         cfg, env_params.dt_s)  # fmt: skip
    done = term | trunc
    obs0, s0 = scenario.reset(k_reset, env_params)
    nxt = jax.tree.map(lambda r, n: jnp.where(done, r, n), s0, new)
    out = {"obs": scale_obs(jnp.where(done, obs0, obs)), "final_obs": scale_obs(obs), "terms": terms,
           "term": term, "trunc": trunc, "collided": new.collided, "reached_goal": new.reached_goal,
           "t_s": info["t_s"]}  # fmt: skip
    return out, nxt, jnp.where(done, 0.0, a)


# module-level jits: every JaxVecEnv of the same size and reward shares one compilation
_reset_all = jax.jit(jax.vmap(_reset_one, in_axes=(0, None)))


@partial(jax.jit, static_argnames=("cfg",))
def _step_all(key, states, prev_actions, actions, env_params: EnvParams, cfg: RewardConfig):
    key, k = jax.random.split(key)
    keys = jax.random.split(k, actions.shape[0])
    out, states, prev_actions = jax.vmap(_step_one, in_axes=(0, 0, 0, 0, None, None))(
        keys, states, prev_actions, actions, env_params, cfg
    )
    return key, out, states, prev_actions


class JaxVecEnv(VecEnv):
    """``n_envs`` worlds stepped together in one jitted call; sb3 auto-reset and info conventions.

    Each finished episode's info carries ``episode`` {r, l}, ``is_success``, ``collided``,
    ``reached_goal``, ``t_s``, ``episode_terms`` (summed reward terms) and ``terminal_observation``.
    """

    render_mode = None

    def __init__(self, n_envs: int, env_params: EnvParams, reward: RewardConfig, seed: int = 0):
        high = np.array([1e3, 1e3, 100, 100, 100, 100, 1, 1e3, 1e3, 1], np.float32)
        low = np.where(np.isin(np.arange(scenario.OBS_SIZE), [6, 9]), 0.0, -high).astype(np.float32)
        obs_space = spaces.Box(scale_obs(low).astype(np.float32), scale_obs(high).astype(np.float32), dtype=np.float32)
        super().__init__(n_envs, obs_space, spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32))
        self.env_params, self.reward = env_params, reward
        self._key = jax.random.PRNGKey(seed)
        self._actions = None
        self._states = None

    def seed(self, seed: int | None = None):
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        return [seed] * self.num_envs

    def reset(self):
        self._key, k = jax.random.split(self._key)
        obs, self._states = _reset_all(jax.random.split(k, self.num_envs), self.env_params)
        self._prev = jnp.zeros((self.num_envs, 2), jnp.float32)
        self._ep_ret = np.zeros(self.num_envs)
        self._ep_len = np.zeros(self.num_envs, int)
        self._ep_terms = None
        return np.array(obs)  # a writable copy: torch warns on read-only arrays

    def step_async(self, actions):
        self._actions = jnp.asarray(actions, jnp.float32).reshape(self.num_envs, 2)

    def step_wait(self):
        self._key, out, self._states, self._prev = _step_all(self._key, self._states, self._prev, self._actions,
                                                             self.env_params, self.reward)  # fmt: skip
        out = {k: np.array(v) if not isinstance(v, dict) else v for k, v in jax.device_get(out).items()}
        terms = {k: np.asarray(v, np.float64) for k, v in out["terms"].items()}
        rewards = sum(terms.values())
        self._ep_terms = terms if self._ep_terms is None else {k: self._ep_terms[k] + v for k, v in terms.items()}
        self._ep_ret += rewards
        self._ep_len += 1
        dones = out["term"] | out["trunc"]
        infos = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {
                "episode": {"r": float(self._ep_ret[i]), "l": int(self._ep_len[i])},
                "is_success": bool(out["reached_goal"][i]), "collided": bool(out["collided"][i]),
                "reached_goal": bool(out["reached_goal"][i]), "t_s": float(out["t_s"][i]),
                "episode_terms": {k: float(v[i]) for k, v in self._ep_terms.items()},
                "terminal_observation": out["final_obs"][i],
                "timed_out": bool(out["trunc"][i]),
                # sb3 bootstraps the value past a truncation unless the timeout counts as terminal
                "TimeLimit.truncated": bool(out["trunc"][i] and not out["term"][i] and not self.reward.timeout_terminal),
            }  # fmt: skip
            self._ep_ret[i], self._ep_len[i] = 0.0, 0
            for v in self._ep_terms.values():
                v[i] = 0.0
        return out["obs"], rewards.astype(np.float32), dones, infos

    def close(self):
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None):
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self, method_name)(*args, **kwargs)] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))


class _EpisodeTerms(gym.Wrapper):
    """Gym path: adds the summed reward terms and the outcome flags to the final step's info."""

    def reset(self, **kwargs):
        self._sums = {}
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        for k, v in info["reward_terms"].items():
            self._sums[k] = self._sums.get(k, 0.0) + v
        if term or trunc:
            info = {**info, "episode_terms": dict(self._sums), "is_success": bool(info["reached_goal"])}
        return obs, r, term, trunc, info


def make_vec_env(backend: str, n_envs: int, mode: str, reward: RewardConfig, seed: int) -> VecEnv:
    if backend == "jax":
        return JaxVecEnv(n_envs, make_params(mode), reward, seed=seed)
    if backend == "gym":
        venv = DummyVecEnv([lambda: Monitor(_EpisodeTerms(ppo_lstm.make_gym_env(mode, reward)))] * n_envs)
        venv.seed(seed)
        return venv
    raise ValueError(f"backend must be 'jax' or 'gym'; got {backend!r}")


# ------------------------------------------------------------------------------------- logging


class CurveCallback(BaseCallback):
    """One learning-curve row per rollout (episodes that ended in it), appended to ``csv_path``."""

    def __init__(self, csv_path: Path, t0: float):
        super().__init__()
        self.csv_path, self.t0 = Path(csv_path), t0
        self._eps: list[dict] = []
        self._recent: list[tuple[bool, bool]] = []

    def _on_training_start(self):
        with open(self.csv_path, "w", newline="") as f:
            csv.writer(f).writerow(CURVE_FIELDS)

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            if "episode" in info:
                self._eps.append({"r": info["episode"]["r"], "l": info["episode"]["l"], "collided": info["collided"],
                                  "goal": info["reached_goal"], "t_s": info["t_s"], **info["episode_terms"]})  # fmt: skip
        return True

    def _on_rollout_end(self):
        if not self._eps:
            return
        eps, self._eps = self._eps, []
        self._recent = (self._recent + [(e["collided"], e["goal"]) for e in eps])[-500:]
        col = np.array([e["collided"] for e in eps], float)
        goal = np.array([e["goal"] for e in eps], bool)
        row = {
            "timesteps": self.num_timesteps, "wall_s": round(time.time() - self.t0, 1), "episodes": len(eps),
            "ep_return_mean": np.mean([e["r"] for e in eps]), "collision_rate": col.mean(), "pass_rate": goal.mean(),
            "timeout_rate": np.mean(~goal & (col == 0)), "ep_len_mean": np.mean([e["l"] for e in eps]),
            "pass_time_s_mean": np.mean([e["t_s"] for e, g in zip(eps, goal) if g]) if goal.any() else float("nan"),
            "collision_rate_last500": np.mean([c for c, _ in self._recent]),
            "pass_rate_last500": np.mean([g for _, g in self._recent]),
        }  # fmt: skip
        for k in ("progress", "collision", "goal", "time", "accel", "jerk", "timeout"):
            row[f"term_{k}"] = np.mean([e[k] for e in eps])
        with open(self.csv_path, "a", newline="") as f:
            csv.writer(f).writerow([_fmt(row[k]) for k in CURVE_FIELDS])


def _fmt(v):
    return f"{v:.6g}" if isinstance(v, (float, np.floating)) else v


def plot_curve(csv_path: Path, png_path: Path) -> None:
    """Four panels of the learning curve against timesteps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    if not rows:
        return
    col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
    t = col["timesteps"]
    fig, ax = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    ax[0, 0].plot(t, col["ep_return_mean"])
    ax[0, 0].set_ylabel("episode return (shaped)")
    ax[0, 1].plot(t, col["collision_rate"], alpha=0.3, color="C3")
    ax[0, 1].plot(t, col["collision_rate_last500"], color="C3", label="collision (last 500 ep.)")
    ax[0, 1].plot(t, col["pass_rate_last500"], color="C2", label="pass (last 500 ep.)")
    ax[0, 1].set_ylabel("rate")
    ax[0, 1].set_ylim(0, 1)
    ax[0, 1].legend()
    ax[1, 0].plot(t, col["ep_len_mean"])
    ax[1, 0].set_ylabel("episode length [steps]")
    ax[1, 1].plot(t, col["pass_time_s_mean"])
    ax[1, 1].set_ylabel("pass time [s]")
    for a in ax[1]:
        a.set_xlabel("timesteps")
    fig.suptitle("PPO-LSTM training (mode drawn at random per episode)")
    fig.tight_layout()
    _atomic(png_path, lambda p: fig.savefig(p, dpi=100), suffix=".png")
    plt.close(fig)


# -------------------------------------------------------------------------------------- export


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
    return _atomic(Path(path), lambda p: np.savez(p, **arrays), suffix=".npz")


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
        a, lstm = model.predict(scale_obs(np.asarray(obs))[None], state=lstm, episode_start=start, deterministic=True)
        start = np.array([False])
        key, k = jax.random.split(key)
        obs, state, _, term, trunc, _ = step(k, state, denormalize_action(jnp.asarray(a[0]), params), params)
        if bool(term) or bool(trunc):
            break
    return np.array(seq)


# ---------------------------------------------------------------------------------------- train


def _atomic(path: Path, write, suffix: str = "") -> Path:
    """Call ``write(tmp_path)`` and rename onto ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would make shipped files unreadable to others
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def _write_json(path: Path, obj) -> Path:
    def write(p):
        with open(p, "w") as f:
            json.dump(obj, f, indent=1, default=float)
            f.write("\n")

    return _atomic(path, write, suffix=".json")


def package_versions() -> dict:
    import gymnasium
    import sb3_contrib
    import stable_baselines3

    import aifdrive

    out = {"python": platform.python_version(), "aifdrive": aifdrive.__version__, "jax": jax.__version__,
           "numpy": np.__version__, "torch": th.__version__, "gymnasium": gymnasium.__version__,
           "stable_baselines3": stable_baselines3.__version__, "sb3_contrib": sb3_contrib.__version__}  # fmt: skip
    try:
        root = Path(__file__).resolve().parents[3]
        git = lambda *a: subprocess.run(["git", "-C", str(root), *a], capture_output=True, text=True,  # noqa: E731
                                        timeout=5).stdout.strip()  # fmt: skip
        out["git_commit"] = git("rev-parse", "HEAD") or None
        # uncommitted changes to the world at training time (the policy was trained on them)
        out["world_uncommitted"] = git("status", "--porcelain", "src/aifdrive/world").splitlines()
    except (OSError, subprocess.SubprocessError):
        out["git_commit"], out["world_uncommitted"] = None, None
    return out


def _policy_kwargs(pk: dict) -> dict:
    return {**pk, "activation_fn": _ACTIVATION_FNS[pk["activation_fn"]]}


def train(
    timesteps: int,
    seed: int = 0,
    out_dir: Path | str = "runs/ppo_lstm",
    *,
    mode: str = "random",
    reward: RewardConfig = RewardConfig(),
    hyperparams: dict | None = None,
    backend: str = "jax",
    eval_episodes_per_mode: int = 100,
    progress_bar: bool = True,
    torch_threads: int = 1,
) -> Path:
    """Train RecurrentPPO("MlpLstmPolicy") and write model, policy.npz, curve, eval and config into out_dir.

    ``hyperparams`` overrides entries of ``HYPERPARAMS`` (``policy_kwargs`` as a whole). Returns out_dir.
    """
    if timesteps < 1:
        raise ValueError(f"timesteps must be at least 1; got {timesteps}")
    hp = {**HYPERPARAMS, **(hyperparams or {})}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    th.set_num_threads(torch_threads)
    t0 = time.time()
    venv = make_vec_env(backend, hp["n_envs"], mode, reward, seed)
    algo_kw = {k: v for k, v in hp.items() if k not in ("n_envs", "policy_kwargs")}
    model = RecurrentPPO("MlpLstmPolicy", venv, seed=seed, device="cpu", verbose=0,
                         policy_kwargs=_policy_kwargs(hp["policy_kwargs"]), **algo_kw)  # fmt: skip
    model.learn(total_timesteps=timesteps, callback=CurveCallback(out / "curve.csv", t0), progress_bar=progress_bar)
    train_wall_s = time.time() - t0
    venv.close()

    _atomic(out / "model.zip", lambda p: model.save(p), suffix=".zip")
    export_policy(model, out / ppo_lstm.POLICY_FILE)
    plot_curve(out / "curve.csv", out / "curve.png")
    # the shipped port must reproduce the torch actor: check it on one full episode
    obs_seq = episode_obs(model, seed=seed)
    parity = float(np.max(np.abs(torch_actions(model, scale_obs(obs_seq)) - jax_actions(out, obs_seq))))
    results = None
    if eval_episodes_per_mode > 0:
        agent = ppo_lstm.make(make_params(mode), checkpoint_dir=out)
        results = ppo_lstm.evaluate(agent, episodes_per_mode=eval_episodes_per_mode, seed=seed + 1000)
        _write_json(out / "eval.json", {"episodes_per_mode": eval_episodes_per_mode, "seed": seed + 1000,
                                        "policy": "deterministic (Gaussian mean)", "results": results})  # fmt: skip
    config = {
        "command": f"aifdrive train-ppo --timesteps {timesteps} --seed {seed} --out {out}",
        "argv": sys.argv, "algorithm": "sb3_contrib.RecurrentPPO", "policy": "MlpLstmPolicy",
        "timesteps": timesteps, "timesteps_done": int(model.num_timesteps), "seed": seed, "mode": mode,
        "backend": backend, "hyperparams": hp, "reward": reward.to_dict(),
        "obs_offset": ppo_lstm.OBS_OFFSET.tolist(), "obs_scale": ppo_lstm.OBS_SCALE.tolist(),
        "env_params": make_params(mode).to_dict(), "torch_threads": torch_threads,
        "train_wall_s": round(train_wall_s, 1), "steps_per_s": round(model.num_timesteps / train_wall_s, 1),
        "total_wall_s": round(time.time() - t0, 1), "parity_max_abs_diff": parity,
        "eval_pooled": None if results is None else results["all"], "versions": package_versions(),
    }  # fmt: skip
    _write_json(out / "config.json", config)
    return out
