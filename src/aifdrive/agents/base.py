"""The one interface every driver implements, so evaluation never knows which agent it runs.

An ``Agent`` bundles a parameter pytree with two pure, jit-able functions:

    state = agent.init(key, agent.params)
    action_mps2, state, info = agent.act(key, state, obs, agent.params)

``obs`` is the world's observation vector (10,) (``aifdrive.world.scenario``); ``action_mps2`` is the
(longitudinal, lateral) acceleration [m/s^2], shape (2,); ``info`` is a dict of arrays of fixed
shapes that explains the decision (e.g. the presence belief B_t(z_p), particles, planned trajectory).
Because both functions are pure, an episode is one ``lax.scan`` and a batch of episodes a ``vmap``.

Every agent's parameters carry its model of the world in ``params.env``. What a driver can see of the world
(``world.params.GEOMETRY_FIELDS``: the road, the truck, its own car's limits) reaches it at each episode's
start through ``with_world``; nothing of a particular world is baked into an agent when it is built, and
every numeric parameter is data, so one compiled program serves every world and every parameter value.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

from aifdrive.world.params import GEOMETRY_FIELDS, EnvParams


class Agent(NamedTuple):
    name: str
    params: Any  # pytree; includes the world parameters the agent's model assumes
    init: Callable  # (key, params) -> state
    act: Callable  # (key, state, obs, params) -> (action_mps2 (2,), state, info)
    # ``act`` with more in info, for the episode page (``aifdrive run``); None: ``act`` says all the agent has
    explain: Callable | None = None


def with_world(params, env: EnvParams):
    """``params`` with the geometry of the episode's world ``env`` in its model ``params.env`` (the agent's other
    assumptions, e.g. about pedestrians, stay its own); an agent without a model of the world (no ``env``)
    sees nothing. Pure: ``env`` may hold tracers."""
    if not hasattr(params, "env"):
        return params
    model = dataclasses.replace(params.env, **{name: getattr(env, name) for name in GEOMETRY_FIELDS})
    return params._replace(env=model) if hasattr(params, "_replace") else dataclasses.replace(params, env=model)
