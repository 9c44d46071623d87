"""The robustness figure: a column per sensor fault, collision rate (top) and time to goal (bottom)
against the fault's level (0 = the fault-free world), one line per agent, mean ± standard error; drawn
from robustness.json (``evaluation.robustness``) alone."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from aifdrive import io as aio  # noqa: E402
from aifdrive.evaluation.robustness import label, point_agents  # noqa: E402

ROWS = (("collision_rate", "collision rate"), ("time_to_goal_s", "time to goal [s]"))


def _series(doc: Mapping, agent: str, fault: str, metric: str):
    """(levels, means, standard errors) of one agent's line in one panel, the fault-free point first."""
    pts = [p for p in doc["points"] if p["agent"] == agent and p["fault"] in ("fault_free", fault)]
    pts = sorted(pts, key=lambda p: p["level"])
    vals = [(p["level"], p[metric]) for p in pts if p[metric] is not None]
    return ([lv for lv, _ in vals], [v["mean"] for _, v in vals], [v["se"] or 0.0 for _, v in vals])


def figure(doc: Mapping, path: Path | str, dpi: int = 130) -> Path:
    """Write the figure of a robustness.json document to ``path`` (PNG, atomically)."""
    faults = list(doc["faults"])
    fig, axes = plt.subplots(len(ROWS), len(faults), figsize=(3.2 * len(faults), 5.4), squeeze=False, sharey="row")
    for j, name in enumerate(faults):
        f = doc["faults"][name]
        for i, (metric, ylabel) in enumerate(ROWS):
            ax = axes[i, j]
            for agent in point_agents(doc):
                x, y, se = _series(doc, agent, name, metric)  # ours told: from the first level
                ax.errorbar(x, y, yerr=se, marker="o", ms=4, capsize=2, label=label(agent))
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(textwrap.fill(f["label"], 34), fontsize=10)  # the automotive label is long
            if i == len(ROWS) - 1:
                ax.set_xlabel(f"{name} [{f['unit']}]")
            if j == 0:
                ax.set_ylabel(ylabel)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"Sensor faults, one at a time: {doc['episodes_per_mode']} episodes per mode, seed {doc['seed']}",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    path = Path(path)
    aio.atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"), suffix=".png")
    plt.close(fig)
    return path
