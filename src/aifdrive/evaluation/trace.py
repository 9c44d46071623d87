"""The trace of one episode on disk: ``trace.csv``, one row per step, the initial state included (its
``config.json``, everything needed to reproduce it, is ``aifdrive.io.write_json``'s). It is written atomically
(a temporary file, then ``os.replace``), so a reader never sees half a file.

The base columns (``TRACE_COLUMNS``) come from the world state alone; a caller that knows more (an agent's
action, belief, plan) passes extra columns, which follow the base ones in the order first seen.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from aifdrive import io as aio

TRACE_COLUMNS = (
    "step", "t_s",
    "ego_x_m", "ego_y_m", "ego_vx_mps", "ego_vy_mps", "ego_ax_mps2", "ego_ay_mps2",
    "ped_exists", "ped_mode", "ped_active", "ped_x_m", "ped_y_m", "ped_vx_mps", "ped_vy_mps", "ped_ay_mps2",
    "ped_visible", "distance_m", "ttc_s", "collided", "reached_goal",
)  # fmt: skip


def state_rows(states, params, n_rows: int | None = None) -> list[dict]:
    """Trace rows (``TRACE_COLUMNS``) of a stacked, time-major ``EnvState`` (first ``n_rows`` steps)."""
    import jax

    from aifdrive.world import scenario

    infos = jax.tree.map(np.asarray, jax.vmap(lambda s: scenario.info(s, params))(states))
    host = jax.tree.map(np.asarray, states)
    n = len(host.step) if n_rows is None else n_rows
    cols = {
        "step": host.step, "t_s": infos["t_s"],
        "ego_x_m": host.ego_xy_m[:, 0], "ego_y_m": host.ego_xy_m[:, 1],
        "ego_vx_mps": host.ego_v_mps[:, 0], "ego_vy_mps": host.ego_v_mps[:, 1],
        "ego_ax_mps2": host.ego_a_mps2[:, 0], "ego_ay_mps2": host.ego_a_mps2[:, 1],
        "ped_exists": infos["ped_exists"], "ped_mode": infos["ped_mode"], "ped_active": infos["ped_active"],
        "ped_x_m": infos["ped_x_m"], "ped_y_m": infos["ped_y_m"],
        "ped_vx_mps": np.zeros_like(infos["ped_vy_mps"]),  # the pedestrian moves only laterally
        "ped_vy_mps": infos["ped_vy_mps"], "ped_ay_mps2": infos["ped_ay_mps2"],
        "ped_visible": infos["ped_visible"], "distance_m": infos["distance_m"], "ttc_s": infos["ttc_s"],
        "collided": infos["collided"], "reached_goal": infos["reached_goal"],
    }  # fmt: skip
    assert tuple(cols) == TRACE_COLUMNS
    return [{k: _scalar(v[i]) for k, v in cols.items()} for i in range(n)]


def episode_length(states, max_steps: int) -> int:
    """Number of trace rows of a stacked episode: up to and including the first terminal step, or the
    truncation step (the initial state is row 0)."""
    done = np.asarray(states.collided) | np.asarray(states.reached_goal)
    hit = np.flatnonzero(done)
    last = int(hit[0]) if hit.size else min(int(max_steps), len(done) - 1)
    return last + 1


def outcome_label(collided: bool, reached_goal: bool) -> str:
    """The word for how an episode ended: 'collided', 'passed' or 'timed out'."""
    return "collided" if collided else ("passed" if reached_goal else "timed out")


def _scalar(v: Any):
    """A NumPy scalar as a plain Python number (bools as 0 / 1 for the CSV)."""
    v = np.asarray(v)
    if v.dtype == bool:
        return int(v)
    if np.issubdtype(v.dtype, np.integer):
        return int(v)
    return float(v)


def _fmt(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "nan" if math.isnan(v) else (("inf" if v > 0 else "-inf") if math.isinf(v) else f"{float(v):.7g}")
    return str(v)


def write_trace_csv(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]], columns: Iterable[str] | None = None) -> Path:
    """Write rows (dicts) as CSV. Columns: ``columns`` if given, else every key in the order first seen;
    a missing value is an empty cell."""
    if columns is None:
        columns = list(dict.fromkeys(k for r in rows for k in r))
    columns = list(columns)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r[c]) if c in r else "" for c in columns])
    return aio.atomic_write_text(path, buf.getvalue())


def read_trace_csv(path: str | os.PathLike) -> list[dict]:
    """Rows of a trace as dicts of floats (the inverse of ``write_trace_csv`` for numeric columns)."""
    with open(path, newline="", encoding="utf-8") as f:
        return [{k: float(v) if v != "" else math.nan for k, v in r.items()} for r in csv.DictReader(f)]

