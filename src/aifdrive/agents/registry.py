"""Every driver by name, so evaluation and the CLI select agents with one string."""

from __future__ import annotations

from aifdrive.agents.base import Agent
from aifdrive.config import UnknownParameter
from aifdrive.world.params import EnvParams


def _active_inference(env, **kw):
    from aifdrive.agents import active_inference

    return active_inference.make(env, **kw)


def _reactive(env, **kw):
    from aifdrive.agents import reactive

    return reactive.make(env, **kw)


def _rule_based(env, **kw):
    from aifdrive.agents import rule_based

    return rule_based.make(env, **kw)


def _ppo_lstm(env, **kw):
    from aifdrive.agents import ppo_lstm

    unknown = sorted(set(kw) - {"checkpoint_dir"})  # its one parameter; refused like the others' unknown ones
    if unknown:
        raise UnknownParameter(unknown[0], "ppo_lstm")
    return ppo_lstm.make(env, **kw)


# the one list of agents, in the paper's table order (baselines first, ours last)
AGENTS = {
    "reactive": _reactive,
    "rule_based": _rule_based,
    "ppo_lstm": _ppo_lstm,
    "active_inference": _active_inference,
}
LABELS = {"reactive": "Reactive", "rule_based": "Rule-based", "ppo_lstm": "PPO-LSTM", "active_inference": "Ours"}
TITLES = {**LABELS, "active_inference": "Ours (active inference)"}  # figure panels


def _open_loop():
    from aifdrive.agents import active_inference

    return active_inference.OPEN_LOOP


# named sets of overrides, per agent: "paper" is the paper's open-loop planner (active_inference.OPEN_LOOP)
PRESETS = {"active_inference": {"paper": _open_loop}}


def preset(name: str, preset_name: str) -> dict:
    """The overrides of the preset ``preset_name`` of agent ``name``; ValueError naming those it has."""
    known = PRESETS.get(name, {})
    if not known:
        raise ValueError(f"--preset: agent {name} has no presets; got {preset_name!r}")
    if preset_name not in known:
        raise ValueError(f"--preset for agent {name} must be one of {', '.join(known)}; got {preset_name!r}")
    return dict(known[preset_name]())


def make(name: str, env: EnvParams, **overrides) -> Agent:
    """The agent called ``name`` for the world ``env``, with parameters overridden by name."""
    if name not in AGENTS:
        raise ValueError(f"agent must be one of {', '.join(AGENTS)}; got {name!r}")
    return AGENTS[name](env, **overrides)
