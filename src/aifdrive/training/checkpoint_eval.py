"""A PPO-LSTM checkpoint's ``eval.json``: the evaluation harness's own run of the JAX agent made from
the checkpoint folder (``ppo_lstm.make(..., checkpoint_dir=...)``), so it reports the tables' metrics.
"""

from __future__ import annotations

from pathlib import Path

from aifdrive import io as aio
from aifdrive.agents.ppo_lstm import checkpoint_path, portable_dir
from aifdrive.evaluation.run import evaluate
from aifdrive.evaluation.spec import AgentSpec, EvalConfig

EVAL_FILE = "eval.json"
# what eval.json keeps of the harness's summary.json (the checkpoint override is the folder itself)
SUMMARY_KEYS = ("agent", "episodes_per_mode", "seed", "pooled_modes", "definitions", "by_mode")


def write_eval_json(checkpoint_dir: Path | str, run_dir: Path | str, episodes_per_mode: int, seed: int,
                    **run_options) -> dict:  # fmt: skip
    """Evaluate the checkpoint's policy with the harness into ``run_dir`` (the behaviour modes;
    ``run_options`` go to ``evaluate``: batch_size, workers, progress, ...) and write its summary to
    ``checkpoint_dir/eval.json``. Returns that document."""
    spec = AgentSpec.of("ppo_lstm", {"checkpoint_dir": portable_dir(checkpoint_dir)})
    res = evaluate(EvalConfig(spec, episodes_per_mode=episodes_per_mode, seed=seed), run_dir, **run_options)
    doc = {**{k: res.summary[k] for k in SUMMARY_KEYS}, "policy": "deterministic (Gaussian mean)"}
    aio.write_json(checkpoint_path(checkpoint_dir) / EVAL_FILE, doc)
    return doc
