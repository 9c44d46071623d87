"""Training of the PPO-LSTM baseline with sb3-contrib's RecurrentPPO (torch; the ``rl`` extra).

``train(timesteps, seed, out_dir)`` writes into ``out_dir``: ``model.zip`` (sb3), ``policy.npz`` (the
actor for the JAX port, ``ppo_lstm.make``), ``curve.csv`` + ``curve.png`` (learning curve, one row per
rollout), ``eval.json`` (the evaluation harness's summary of the exported JAX policy; the harness's run
folder in ``eval/``) and, last, ``config.json`` (hyperparameters, reward terms, seed, timesteps, wall
time, versions, git revision). Every file is written atomically, so a crash never leaves a half-written
checkpoint.
"""

from __future__ import annotations

import csv
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from sb3_contrib import RecurrentPPO
from stable_baselines3.common.callbacks import BaseCallback

from aifdrive import io as aio
from aifdrive.agents import ppo_lstm
from aifdrive.training import export
from aifdrive.training.checkpoint_eval import write_eval_json
from aifdrive.training.envs import make_vec_env
from aifdrive.training.reward import collision_knob, make_reward
from aifdrive.world.params import make_params

# Why these values (rl-baselines3-zoo's ppo_lstm settings for small continuous tasks, adapted):
# - n_envs 16 x n_steps 128 = 2048 steps per rollout (~40 episodes of ~50 steps): enough episodes per
#   update to see the rare, mode-dependent collisions; 128 steps covers a whole episode for BPTT.
# - batch_size 1024 (2 minibatches), n_epochs 5: few, large minibatches because on one core the cost
#   is per minibatch (RecurrentPPO pads sequences); measured ~5x the steps/s of 256 x 10.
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
EVAL_SEED_OFFSET = 1000  # eval.json's harness seed = training seed + this: other episodes than training's

BASE_CURVE_FIELDS = ("timesteps", "wall_s", "episodes", "ep_return_mean", "collision_rate", "pass_rate",
                     "timeout_rate", "ep_len_mean", "pass_time_s_mean", "collision_rate_last500",
                     "pass_rate_last500")  # fmt: skip


def curve_fields(reward) -> tuple[str, ...]:
    """curve.csv's columns: the base columns, then the mean of each of the reward's named terms."""
    return BASE_CURVE_FIELDS + tuple(f"term_{k}" for k in reward.TERM_NAMES)


# ------------------------------------------------------------------------------------- learning curve


class CurveCallback(BaseCallback):
    """One learning-curve row per rollout (episodes that ended in it), appended to ``csv_path``.
    Its ``pass_rate`` is the share of training episodes that reached the goal."""

    def __init__(self, csv_path: Path, t0: float, reward):
        super().__init__()
        self.csv_path, self.t0, self.terms, self.fields = Path(csv_path), t0, reward.TERM_NAMES, curve_fields(reward)
        self._eps: list[dict] = []
        self._recent: list[tuple[bool, bool]] = []

    def _on_training_start(self):
        with open(self.csv_path, "w", newline="") as f:
            csv.writer(f).writerow(self.fields)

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
        for k in self.terms:
            row[f"term_{k}"] = np.mean([e[k] for e in eps])
        with open(self.csv_path, "a", newline="") as f:
            csv.writer(f).writerow([_fmt(row[k]) for k in self.fields])


def _fmt(v):
    return f"{v:.6g}" if isinstance(v, (float, np.floating)) else v


def plot_curve(csv_path: Path, png_path: Path) -> None:
    """Four panels of the learning curve against timesteps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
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
    aio.atomic_write(png_path, lambda p: fig.savefig(p, dpi=100), suffix=".png")
    plt.close(fig)


# ------------------------------------------------------------------------------------------ train


def _policy_kwargs(pk: dict) -> dict:
    return {**pk, "activation_fn": _ACTIVATION_FNS[pk["activation_fn"]]}


def _write_policy(model, out: Path, seed: int) -> float:
    """model.zip, the JAX port of its actor (policy.npz) and curve.png; returns the port's largest action
    difference from the torch actor (``export.parity_max_abs_diff``), which it must reproduce."""
    aio.atomic_write(out / "model.zip", model.save, suffix=".zip")
    export.export_policy(model, out / ppo_lstm.POLICY_FILE)
    plot_curve(out / "curve.csv", out / "curve.png")
    return export.parity_max_abs_diff(model, out, seed=seed)


def train(
    timesteps: int,
    seed: int = 0,
    out_dir: Path | str = "runs/ppo_lstm",
    *,
    mode: str = "random",
    reward=None,
    hyperparams: dict | None = None,
    backend: str = "jax",
    eval_episodes_per_mode: int = 100,
    eval_workers: int | None = None,
    progress_bar: bool = True,
    torch_threads: int = 1,
) -> Path:
    """Train RecurrentPPO("MlpLstmPolicy") and write model, policy.npz, curve, eval and config into out_dir.

    ``reward``: a ``reward.REWARDS`` configuration (None: ``make_reward()``, the shared preferences);
    ``hyperparams`` overrides entries of ``HYPERPARAMS`` (``policy_kwargs`` as a whole);
    ``eval_episodes_per_mode`` 0 skips eval.json; ``eval_workers``: the harness's worker processes (None:
    one per core; 0: this process, whose compiled agents are cached by folder name, so a second training
    into the same folder in the same process would be evaluated with the first policy). Returns out_dir.
    """
    if timesteps < 1:
        raise ValueError(f"timesteps must be at least 1; got {timesteps}")
    hp = {**HYPERPARAMS, **(hyperparams or {})}
    reward = make_reward() if reward is None else reward
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    th.set_num_threads(torch_threads)
    t0 = time.time()
    venv = make_vec_env(backend, hp["n_envs"], mode, reward, seed)
    algo_kw = {k: v for k, v in hp.items() if k not in ("n_envs", "policy_kwargs")}
    model = RecurrentPPO("MlpLstmPolicy", venv, seed=seed, device="cpu", verbose=0,
                         policy_kwargs=_policy_kwargs(hp["policy_kwargs"]), **algo_kw)  # fmt: skip
    model.learn(total_timesteps=timesteps, callback=CurveCallback(out / "curve.csv", t0, reward), progress_bar=progress_bar)
    train_wall_s = time.time() - t0
    venv.close()

    parity = _write_policy(model, out, seed)
    evaluation = None
    if eval_episodes_per_mode > 0:
        shutil.rmtree(out / "eval", ignore_errors=True)  # an earlier policy's run: the harness would refuse it
        evaluation = write_eval_json(out, out / "eval", eval_episodes_per_mode, seed + EVAL_SEED_OFFSET,
                                     workers=eval_workers, progress=progress_bar)  # fmt: skip
    knob, value = collision_knob(reward.to_dict())
    config = {
        "command": f"aifdrive train-ppo --timesteps {timesteps} --seed {seed} --reward {reward.name} "
                   f"--{knob.replace('_', '-')} {value:g} --out {out}",
        "argv": sys.argv, "algorithm": "sb3_contrib.RecurrentPPO", "policy": "MlpLstmPolicy",
        "timesteps": timesteps, "timesteps_done": int(model.num_timesteps), "seed": seed, "mode": mode,
        "backend": backend, "hyperparams": hp, "reward_name": reward.name, "reward": reward.to_dict(),
        "obs_offset": ppo_lstm.OBS_OFFSET.tolist(), "obs_scale": ppo_lstm.OBS_SCALE.tolist(),
        "env_params": make_params(mode).to_dict(), "torch_threads": torch_threads,
        "train_wall_s": round(train_wall_s, 1), "steps_per_s": round(model.num_timesteps / train_wall_s, 1),
        "total_wall_s": round(time.time() - t0, 1), "parity_max_abs_diff": parity,
        "eval_pooled": None if evaluation is None else evaluation["by_mode"]["all"],
        "versions": aio.package_versions(), "git_revision": aio.git_revision(),
    }  # fmt: skip
    aio.write_json(out / "config.json", config, indent=1)
    return out
