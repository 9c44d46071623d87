"""Rule-based baseline (paper 4.5.1): the Reactive MPPI planner plus a hand-crafted rule — while
approaching and passing the occluder it is forced to a constant low speed (``zone_speed_mps`` between
``zone_start_x_m`` and ``zone_end_x_m``; before the zone it brakes at ``zone_decel_mps2`` so that it
enters at that speed). How the defaults were chosen: docs/experiments.md, "What zone speed for the rule-based driver?".
"""

from __future__ import annotations

from aifdrive.agents import reactive
from aifdrive.agents.base import Agent
from aifdrive.world.params import EnvParams

DEFAULT_ZONE_SPEED_MPS = 5.0


def make(env: EnvParams | None = None, **overrides) -> Agent:
    overrides.setdefault("zone_speed_mps", DEFAULT_ZONE_SPEED_MPS)
    return Agent(name="rule_based", params=reactive.make_params(env, **overrides), init=reactive.init, act=reactive.act)
