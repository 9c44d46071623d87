"""What the commands share: their one-line bad-input errors, the parsing of agent and world overrides and of
presets, the help texts, the modes, the world of one suite episode, and the batching options.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import typer
from typer.core import TyperGroup

from aifdrive.evaluation.batch import DEFAULT_BATCH


class OneLineErrors(TyperGroup):
    """Click's usage errors (an unknown command or option, a wrong type, a value out of its range) as
    one line and exit code 2, like every other bad input, instead of usage, hint and a panel."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except Exception as err:  # click's UsageError: typer vendors click, so match it by its shape
            if getattr(err, "exit_code", None) != 2 or not hasattr(err, "format_message"):
                raise
            raise bad_input(ValueError(err.format_message())) from None


def parse_overrides(items: list[str] | None) -> dict:
    """``["dt_s=0.05", "max_steps=200"]`` -> ``{"dt_s": 0.05, "max_steps": 200}``: only split and convert
    (``spec.parse_pairs``); names, types and ranges are checked by ``spec.world_items``."""
    from aifdrive.evaluation.spec import parse_pairs

    return parse_pairs(items, "--param", "NAME")


def world_overrides(items: list[str] | None, mode_hint: str) -> dict:
    """-p NAME=VALUE items as checked world overrides; ``mode_hint`` says where this command sets the mode."""
    from aifdrive.evaluation.spec import world_items

    return dict(world_items(parse_overrides(items), mode_hint=mode_hint))


def agent_overrides(agent: str, preset: str | None, set_) -> dict:
    """The agent's overrides: the preset's (``agents.registry.PRESETS``), then ``--set``, which wins."""
    from aifdrive.agents import registry
    from aifdrive.evaluation import spec

    return {**(registry.preset(agent, preset) if preset is not None else {}), **spec.parse_set(set_)}


PRESET_HELP = ("a named set of agent overrides, under --set: paper (active_inference: the paper's open-loop "
                "planner, agents.active_inference.OPEN_LOOP)")


def comma_list(text: str | None) -> tuple[str, ...]:
    """"a, b,,c" -> ("a", "b", "c")."""
    return tuple(t.strip() for t in (text or "").split(",") if t.strip())


def bad_input(err: Exception) -> typer.Exit:
    """One line on stderr, exit code 2 (click's code for a usage error), no traceback."""
    typer.echo(f"Error: {err}", err=True)
    return typer.Exit(code=2)


SET_HELP = "agent parameter override KEY=VALUE (repeatable; ints, floats, true/false parsed)"
WORLD_HELP = "world parameter override NAME=VALUE (repeatable): every mode's world and the agent's model of it"
SUITE_HELP = "a family of worlds (aifdrive.world.suite: paper, varied): every episode draws its own world"
SPLIT_HELP = "with --suite: train or test (disjoint episodes; tune on train only)"
MODES_HELP = "all or a comma-separated list of modes [default: all, or with --suite the 5 and none]"


def suite_world(suite: str, split: str, seed: int, mode: str, overrides: dict):
    """The world that episode ``seed`` of ``suite`` drew; ValueError when the seed is not one of ``split``'s."""
    from aifdrive.world import suite as suite_lib

    world = suite_lib.episode_world(suite, split, seed, mode, overrides)  # refuses a bad suite, split or override
    if suite_lib.split_seed(seed, split) != seed:
        raise ValueError(f"--seed {seed} is not a seed of the {split} split ({'even' if split == 'train' else 'odd'} "
                         "seeds); take one from a suite run's episodes.csv")  # fmt: skip
    return world


def command_modes(text: str | None, suite: str | None) -> tuple[str, ...]:
    """--modes, by default the five behaviour modes, and with --suite the suite's (the five and the empty road)."""
    from aifdrive.evaluation.spec import parse_modes
    from aifdrive.world import suite as suite_lib

    if text is None:
        return suite_lib.modes(suite) if suite is not None else parse_modes("all")
    return parse_modes(text)


class Batching(NamedTuple):
    """How batches run: the options evaluate, ablate and reproduce share, as their library functions name them."""

    workers: Optional[int]
    batch_size: int
    backend: str
    address: Optional[str]
    progress: bool


BATCHING_OPTIONS = (  # Batching's fields as command-line options
    typer.Option(None, min=0, help="worker processes (default: one per core; 0 = run in this process)"),
    typer.Option(DEFAULT_BATCH, min=1, help="episodes per batch (one compiled lax.map, one episode after another)"),
    typer.Option("local", help="local (process pool) or ray"),
    typer.Option(None, help="Ray cluster address (with --backend ray), e.g. auto"),
    typer.Option(True, help="show progress bars"),
)


