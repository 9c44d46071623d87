"""The one interface every driver implements, so evaluation never knows which agent it runs.

An ``Agent`` bundles a parameter pytree with two pure, jit-able functions:

    state = agent.init(key, agent.params)
    action_mps2, state, info = agent.act(key, state, obs, agent.params)

``obs`` is the world's observation vector (10,) (``aifdrive.world.scenario``); ``action_mps2`` is the
(longitudinal, lateral) acceleration [m/s^2], shape (2,); ``info`` is a dict of arrays of fixed
shapes that explains the decision (e.g. the presence belief B_t(z_p), particles, planned trajectory).
Because both functions are pure, an episode is one ``lax.scan`` and a batch of episodes a ``vmap``.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple


class Agent(NamedTuple):
    name: str
    params: Any  # pytree; includes the world parameters the agent's model assumes
    init: Callable  # (key, params) -> state
    act: Callable  # (key, state, obs, params) -> (action_mps2 (2,), state, info)
