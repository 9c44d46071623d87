"""What an evaluation runs: the agent (by name and overrides), the modes, the episode count, and the seed
of every episode.

Seeds. Episode i of mode m in a run with seed S uses the integer seed ``episode_seed(S, m, i)`` (a hash
of the three; ``aifdrive run --mode m --seed <it>`` replays it) and the key ``PRNGKey(seed)``, split as
``rollout.start`` does. Nothing else enters: the outcome does not depend on the batch an episode ran
in, the worker, or the order. Every agent and every ablation configuration meets the same pedestrians
(common random numbers), which sharpens comparisons between rows.

The agent's model never knows the mode. World overrides (``EvalConfig.world``, the command line's
``-p NAME=VALUE``) change every mode's world; the agent sees what a driver sees of it (road, truck, its own car:
``world.params.GEOMETRY_FIELDS``) when each episode starts, and nothing else of it.
"""

from __future__ import annotations

import hashlib
import numbers
from dataclasses import dataclass, fields
from typing import Any, Callable, Mapping, Sequence

from aifdrive.world import suite as suite_lib
from aifdrive.world.params import MODE_NAMES, MODES, EnvParams, make_params

SEED_RULE = "blake2b('S/mode/i')[:4] & 0x7fffffff"


def episode_seed(seed: int, mode: str, episode: int) -> int:
    """The integer seed of episode ``episode`` of ``mode`` in a run with ``seed`` (``SEED_RULE``)."""
    digest = hashlib.blake2b(f"{seed}/{mode}/{episode}".encode(), digest_size=8).digest()
    return int.from_bytes(digest[:4], "big") & 0x7FFFFFFF


def suite_episode_seed(seed: int, suite: str, split: str, mode: str, episode: int) -> int:
    """The integer seed of an episode of a suite run: ``episode_seed`` of the mode named "<suite>:<mode>", made
    its split's (``suite.split_seed``), so that no suite episode is one of the plain runs' and train and test
    never share one."""
    return suite_lib.split_seed(episode_seed(seed, f"{suite}:{mode}", episode), split)


def agent_world(world: Sequence[tuple[str, Any]] = ()):
    """The world the agent models: mode ``random``, with the world overrides ``world``."""
    return make_params("random", **dict(world))


def world_items(world: Mapping[str, Any] | Sequence[tuple[str, Any]] | None,
                mode_hint: str = "choose the modes with --modes") -> tuple[tuple[str, Any], ...]:
    """World overrides as sorted (name, value) pairs, checked and typed (numbers of float fields as
    floats, true or false for a bool field): ValueError naming a parameter that is not a world parameter,
    has the wrong type or is out of its range. ``mode_hint`` (the mode is no override) says where the caller sets the mode."""
    items = tuple(sorted(dict(world or {}).items()))
    types = {f.name: f.type for f in fields(EnvParams) if f.name != "mode"}
    out = []
    for name, value in items:
        if name == "mode":
            raise ValueError(f"mode is not a world parameter; {mode_hint}")
        if name not in types:
            raise ValueError(f"unknown world parameter {name!r}; see the fields of aifdrive.world.params.EnvParams")
        if types[name] in (bool, "bool"):
            if not isinstance(value, bool):
                raise ValueError(f"world parameter {name} must be true or false; got {value!r}")
            out.append((name, value))
            continue
        whole = types[name] in (int, "int")
        if isinstance(value, bool) or not isinstance(value, numbers.Integral if whole else numbers.Real):
            raise ValueError(f"world parameter {name} must be {'an integer' if whole else 'a number'}; got {value!r}")
        out.append((name, int(value) if whole else float(value)))
    agent_world(out)  # ranges and combinations, each refused naming the parameter
    return tuple(out)


@dataclass(frozen=True)
class AgentSpec:
    """An agent by name and overrides, rebuilt in each worker. ``factory(name, env, **overrides)``
    defaults to ``agents.registry.make``; tests pass their own (a module-level function)."""

    name: str
    overrides: tuple[tuple[str, Any], ...] = ()
    factory: Callable | None = None

    @classmethod
    def of(cls, name: str, overrides: Mapping[str, Any] | None = None, factory: Callable | None = None) -> "AgentSpec":
        return cls(name, tuple(sorted((overrides or {}).items())), factory)

    def build(self, world: Sequence[tuple[str, Any]] = ()):
        """The agent, with ``agent_world(world)`` as its model: building it for the world overrides checks that
        the agent can drive that world (ValueError naming the parameter). The batches run the agent built for
        no override; each episode shows it its world's geometry (``agents.base.with_world``)."""
        if self.factory is None:
            from aifdrive.agents import registry

            return registry.make(self.name, agent_world(world), **dict(self.overrides))
        return self.factory(self.name, agent_world(world), **dict(self.overrides))


@dataclass(frozen=True)
class EvalConfig:
    """One agent configuration, ``episodes_per_mode`` episodes of each of ``modes``, seeded by ``seed``,
    in the world with the overrides ``world`` (a mapping or pairs; stored as sorted pairs). With ``suite`` (a
    family of ``world.suite``) every episode draws its own world from the family, in ``split``; its seeds are
    the split's (``suite.split_seed``) and the empty road has the family's share of episodes."""

    agent: AgentSpec
    modes: tuple[str, ...] = MODES
    episodes_per_mode: int = 120
    seed: int = 0
    world: tuple[tuple[str, Any], ...] = ()
    suite: str | None = None
    split: str = "train"

    def __post_init__(self):
        object.__setattr__(self, "world", world_items(self.world))
        if self.suite is not None:
            suite_lib.check(self.suite, self.split)
            suite_lib.episode_world(self.suite, self.split, 0, "random", dict(self.world))  # a drawn field set: refused
        if self.episodes_per_mode < 1:
            raise ValueError(f"episodes_per_mode must be >= 1; got {self.episodes_per_mode}")
        if not 0 <= self.seed < 2**31:
            raise ValueError(f"seed must be in [0, 2^31); got {self.seed}")
        if not self.modes:
            raise ValueError("modes must name at least one mode")
        bad = [m for m in self.modes if m not in MODE_NAMES]
        if bad:
            raise ValueError(f"unknown mode {bad[0]!r}; modes are {', '.join(MODE_NAMES)} (or all)")

    def n_episodes(self, mode: str) -> int:
        """Episodes of ``mode``: ``episodes_per_mode``, the empty road's weighed by a suite's family."""
        return self.episodes_per_mode if self.suite is None else suite_lib.n_episodes(self.suite, mode,
                                                                                      self.episodes_per_mode)

    def episode_seed(self, mode: str, episode: int) -> int:
        """The integer seed of an episode: ``episode_seed``, or in a suite ``suite_episode_seed``."""
        if self.suite is None:
            return episode_seed(self.seed, mode, episode)
        return suite_episode_seed(self.seed, self.suite, self.split, mode, episode)


# ---- the command line's spellings of a spec -----------------------------------------------------


def parse_modes(text: str) -> tuple[str, ...]:
    """``"all"`` -> the five behaviour modes; ``"hesitant,none"`` -> those (order kept, repeats dropped)."""
    out: list[str] = []
    for tok in (t.strip() for t in text.split(",")):
        for m in MODES if tok == "all" else (tok,):
            if m not in MODE_NAMES:
                raise ValueError(f"unknown mode {m!r} in --modes; use all or a list of {', '.join(MODE_NAMES)}")
            if m not in out:
                out.append(m)
    if not out:
        raise ValueError("--modes is empty")
    return tuple(out)


def parse_value(text: str) -> Any:
    """``"8"`` -> 8, ``"0.3"`` -> 0.3, ``"false"`` -> False; anything else stays text."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_pairs(items: Sequence[str] | None, option: str = "--set", name: str = "KEY") -> dict:
    """``["rho_h=0.1", "use_conditional_reset=false"]`` -> ``{"rho_h": 0.1, "use_conditional_reset": False}``: only
    split and convert (``parse_value``); ValueError naming ``option`` for an item that is not NAME=VALUE."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{option} must look like {name}=VALUE; got {item!r}")
        out[key.strip()] = parse_value(value)
    return out


def parse_set(items: Sequence[str] | None) -> dict:
    """--set KEY=VALUE items (``parse_pairs``)."""
    return parse_pairs(items)
