"""The frontier figure: collision rate against time to goal, every point of every agent with standard-error
bars, each agent's Pareto front as a step line, and the paper's four operating points (whose x is their
PT, the paper reports no time to goal); drawn from frontier.json (``evaluation.frontier``) alone."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from aifdrive import io as aio  # noqa: E402
from aifdrive.agents.registry import AGENTS, LABELS  # noqa: E402
from aifdrive.evaluation import report  # noqa: E402

COLORS = {a: f"C{i}" for i, a in enumerate(AGENTS)}


def _xy(pt: Mapping):
    """(TTG, CR, TTG se, CR se) of a point record; None when it has no time to goal."""
    t, c = pt["time_to_goal_s"], pt["collision_rate"]
    if t is None or c is None:
        return None
    return t["mean"], c["mean"], t["se"] or 0.0, c["se"] or 0.0


def figure(doc: Mapping, path: Path | str, dpi: int = 130) -> Path:
    """Write the figure of a frontier.json document to ``path`` (PNG, atomically)."""
    fig, ax = plt.subplots(figsize=(7.0, 4.8))
    paper = report.paper_results()["baseline"]["all"]
    for agent in doc["agents"]:
        color, label = COLORS.get(agent, "k"), LABELS.get(agent, agent)
        pts = {p["label"]: _xy(p) for p in doc["points"] if p["agent"] == agent}
        vals = [v for v in pts.values() if v is not None]
        if vals:
            x, y, xe, ye = zip(*vals)
            ax.errorbar(x, y, xerr=xe, yerr=ye, fmt="o", ms=4, capsize=2, color=color, alpha=0.8, label=label)
        front = [pts[k] for k in doc["fronts"][agent] if pts.get(k) is not None]
        if front:
            ax.step([v[0] for v in front], [v[1] for v in front], where="post", color=color, lw=1.2)
        if agent in paper:
            ax.plot(paper[agent]["pass_time_s"][0], paper[agent]["collision_rate"][0], marker="*", ms=11, ls="none",
                    mfc="none", mec=color, label=f"{label}, paper (x: PT)")  # fmt: skip
    ax.set_xlabel(f"time to goal [s] (a timeout counted at {doc['time_limit_s']:g} s)")
    ax.set_ylabel("collision rate")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"Safety-efficiency frontier: {doc['episodes_per_mode']} episodes per mode, seed {doc['seed']}", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    aio.atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"), suffix=".png")
    plt.close(fig)
    return path
