"""Command line: ``aifdrive COMMAND``. Commands only parse arguments and call library functions.

Bad input (an unknown mode, a parameter outside its range) ends with a one-line message naming the
parameter and exit code 2, before anything runs.
"""

from __future__ import annotations

import enum
from dataclasses import fields
from pathlib import Path
from typing import List, Optional

import typer

from aifdrive.world.params import MODE_NAMES, EnvParams

app = typer.Typer(
    help="Active-inference driving past an occluded pedestrian (HRI '26), in JAX.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
)

Mode = enum.Enum("Mode", {name: name for name in MODE_NAMES}, type=str)


@app.callback()
def _main() -> None:
    """Active-inference driving past an occluded pedestrian (HRI '26), in JAX."""


def parse_overrides(items: list[str] | None) -> dict:
    """``["dt_s=0.05", "max_steps=200"]`` -> ``{"dt_s": 0.05, "max_steps": 200}`` (world parameter names)."""
    types = {f.name: f.type for f in fields(EnvParams)}
    out: dict = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--param must look like NAME=VALUE; got {item!r}")
        if name == "mode":
            raise ValueError("set the mode with --mode, not --param")
        if name not in types:
            raise ValueError(f"unknown world parameter {name!r}; see the fields of aifdrive.world.params.EnvParams")
        try:
            out[name] = int(value) if types[name] in (int, "int") else float(value)
        except ValueError:
            kind = "an integer" if types[name] in (int, "int") else "a number"
            raise ValueError(f"--param {name} must be {kind}; got {value!r}") from None
    return out


def _bad_input(err: Exception) -> typer.Exit:
    """One line on stderr, exit code 2 (click's code for a usage error), no traceback."""
    typer.echo(f"Error: {err}", err=True)
    return typer.Exit(code=2)


@app.command()
def simulate(
    mode: Mode = typer.Option("random", help="pedestrian behaviour mode"),
    seed: int = typer.Option(0, min=0, help="episode seed (same episode as gymnasium reset(seed=...))"),
    out: Path = typer.Option(Path("runs/sim"), help="output folder for trace.csv, config.json, episode.gif"),
    param: Optional[List[str]] = typer.Option(None, "--param", "-p", help="world parameter override NAME=VALUE (repeatable)"),
    gif: bool = typer.Option(True, help="write episode.gif"),
) -> None:
    """Drive one episode with a cruise driver (holds 10 m/s) and write its trace, config and GIF."""
    from aifdrive.evaluation import simulate as sim

    try:  # every input is checked before anything runs
        overrides = parse_overrides(param)
        sim.check_inputs(mode.value, seed, out, overrides)
    except ValueError as err:
        raise _bad_input(err) from None
    typer.echo(sim.simulate(mode.value, seed, out, overrides=overrides, gif=gif).summary())


if __name__ == "__main__":
    app()
