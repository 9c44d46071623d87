"""The record of one episode on disk: ``trace.csv`` (one row per step, the initial state included) and
``config.json`` (everything needed to reproduce it). Both are written atomically (a temporary file, then
``os.replace``), so a reader never sees half a file.

The base columns (``TRACE_COLUMNS``) come from the world state alone; a caller that knows more (an agent's
action, belief, plan) passes extra columns, which follow the base ones in the order first seen.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import subprocess
import sys
import warnings
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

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


def outcome(collided: bool, reached_goal: bool) -> str:
    """'collided', 'passed' or 'timed out'."""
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


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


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
    return atomic_write_text(path, buf.getvalue())


def read_trace_csv(path: str | os.PathLike) -> list[dict]:
    """Rows of a trace as dicts of floats (the inverse of ``write_trace_csv`` for numeric columns)."""
    with open(path, newline="", encoding="utf-8") as f:
        return [{k: float(v) if v != "" else math.nan for k, v in r.items()} for r in csv.DictReader(f)]


def _jsonable(v: Any):
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.ndarray, np.generic)) or hasattr(v, "__array__"):
        a = np.asarray(v)
        return _jsonable(a.tolist()) if a.ndim else _jsonable(a.item())
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)  # JSON has no inf / nan
    if isinstance(v, Path):
        return str(v)
    return v


def write_config_json(path: str | os.PathLike, config: Mapping[str, Any]) -> Path:
    """Write a config dict (NumPy / JAX values allowed) as indented JSON, atomically."""
    return atomic_write_text(path, json.dumps(_jsonable(config), indent=2, sort_keys=False) + "\n")


def package_versions() -> dict[str, str | None]:
    """Versions of Python and the packages a result depends on (None where not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("aifdrive", "jax", "jaxlib", "numpy", "gymnasium", "matplotlib", "imageio"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_revision(cwd: str | os.PathLike | None = None) -> str | None:
    """The source tree's commit (with '-dirty' when it has uncommitted changes), or None outside git."""
    cwd = Path(cwd) if cwd is not None else Path(__file__).resolve().parent

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=5, check=True).stdout.strip()

    try:
        with warnings.catch_warnings():  # git is a fork+exec child: JAX's fork warning does not apply
            warnings.simplefilter("ignore", RuntimeWarning)
            rev = git("rev-parse", "HEAD")
            dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{rev}-dirty" if dirty else rev


def run_metadata() -> dict[str, Any]:
    """What every config.json records besides its own settings: versions, revision, command line."""
    return {
        "versions": package_versions(),
        "git_revision": git_revision(),
        "command": [Path(sys.argv[0]).name, *sys.argv[1:]],
        "platform": platform.platform(),
    }
