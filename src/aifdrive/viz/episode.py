"""The pictures of one recorded agent episode (``aifdrive run``): episode.png (trajectory, speed and
B_t(z_p) over time, or the actions for an agent without a belief) and episode.gif (the world with what
the agent has to show: particles, plan and belief gauge; see ``animation.agent_overlay``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aifdrive.evaluation import single
from aifdrive.viz import animation, plots
from aifdrive.world.params import EnvParams


def write_pictures(rec: single.EpisodeRecord, env: EnvParams, out_dir: Path | str, title: str, *,
                   gif: bool = True) -> list[Path]:  # fmt: skip
    """episode.png (and episode.gif) into ``out_dir``; returns the paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = single.trace_rows(rec, env)
    cols = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    if np.all(np.isnan(cols["presence_belief"])):  # an agent without a belief: its panel shows the actions
        del cols["presence_belief"]
    paths = [out_dir / "episode.png"]
    plots.episode_figure(cols, env, paths[0], title=title)
    if gif:
        paths += animation.write_animations([out_dir / "episode.gif"], rec.episode.state, rec.episode.info, env)
    return paths
