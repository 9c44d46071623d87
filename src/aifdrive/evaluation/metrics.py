"""The paper's table metrics (section 4.1.2) from per-episode outcomes, and the one glossary of the words
the evaluation's outputs use (episodes.csv columns, summary.json keys, table headers).

Per episode (``rollout.outcome`` and ``rollout.metrics``; a row of episodes.csv):

- ``collided``: the ego hit the pedestrian.
- ``passed``: the ego reached the goal line (without a collision): the runs PT is over. This is not
  the paper's "pass" of PR; see ``pass_rate``.
- ``timed_out``: neither collided nor passed within the step limit (such a run avoided a collision).
- ``pass_time_s``: time to the goal line, nan unless ``passed``.
- ``min_distance_m``: the smallest distance from the ego's footprint to the pedestrian (inf without one).
- ``min_ttc_s``: the smallest time to collision (capped); ``n_steps``: agent steps the episode ran.
- ``min_centre_distance_m``: the smallest distance from the ego's centre to the pedestrian (inf without
  one): the paper's MD, which is centre to centre (``scenario.ped_centre_distance_m``).
- ``max_y_m``: the largest y of the ego's centre (the ego lane is centred on y = 0, y to the left).
- ``oncoming_lane_s``: the time the ego's centre spends beyond the line between its lane and the
  oncoming one (y > ``scenario.lane_line_y_m`` = road_right_edge_y_m + lane_width_m, 1.75 m by
  default): dt_s x the steps that end there.

Per set of episodes (``summarize``; a mode's entry of summary.json, a row of a table):

- ``pass_rate`` = the paper's PR = 1 - CR: a timed-out run avoids a collision and counts as a pass,
  so PR is not the share of ``passed`` runs (that share is ``n_reached_goal`` / ``n_episodes``).
- ``collision_rate`` = CR; ``pass_time_s``, ``min_distance_m``, ``min_ttc_s`` = PT, MD, TTC: each a
  mean and standard error over its population, which ``DEFINITIONS`` gives (every summary.json
  records that text as ``definitions``).
- ``n_episodes``, ``n_collided``, ``n_reached_goal`` (runs that ``passed``), ``n_timed_out``.
- ``min_centre_distance_m`` (MD's population), ``max_y_m``, ``oncoming_lane_s`` (every run): mean and
  standard error as well; not in the tables. ``None`` for rows without the column (an episodes.csv
  written before it existed).
- ``"all"`` (``POOLED``): the runs of the five behaviour modes together.
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping, Sequence

import numpy as np

# keys as in data/paper_results.json, in the paper's column order
METRICS = ("pass_rate", "collision_rate", "pass_time_s", "min_distance_m", "min_ttc_s")
SHORT = {"pass_rate": "PR", "collision_rate": "CR", "pass_time_s": "PT", "min_distance_m": "MD", "min_ttc_s": "TTC"}
TTC_CAP_S = 10.0
POOLED = "all"  # the paper's "averaged across 5 scenarios": all runs of the behaviour modes together

# the population of each metric and the standard error, as every summary.json records them
DEFINITIONS = """Populations (the paper says "successful runs" for PT, MD and TTC; PR = "avoids a collision"):

- CR: every run; share with a collision.        PR = 1 - CR (a timed-out run counts as a pass).
- PT: runs that reached the goal (a timed-out run has no pass time).
- MD, TTC: successful runs = runs without a collision (PR's population, timed-out runs included).
  MD ignores runs without a pedestrian (distance inf, mode ``none``); TTC is capped at 10 s (a run with
  no pedestrian, or one never on a collision course, has TTC = cap), as the paper's saturated values show.
- min_centre_distance_m (the paper's MD, centre to centre; MD above is from the ego's footprint): MD's
  population. max_y_m, oncoming_lane_s (the ego's use of the oncoming lane): every run.

Standard error = sample standard deviation (ddof = 1) / sqrt(n); for a rate p that is sqrt(p(1-p)/(n-1)).
A metric with no run in its population is ``None`` (the paper's table prints it as "-"); one run gives
a mean and se ``None``."""


def mean_se(values: Iterable[float]) -> dict | None:
    """{"mean", "se", "n"} of the values (se None for one value); None when there are none."""
    x = np.asarray(list(values), dtype=np.float64)
    if x.size == 0:
        return None
    se = float(np.std(x, ddof=1) / math.sqrt(x.size)) if x.size > 1 else None
    return {"mean": float(np.mean(x)), "se": se, "n": int(x.size)}


def column(rows: Sequence[Mapping], key: str) -> np.ndarray:
    """One column of episode rows as float64 (bools as 0 / 1)."""
    return np.asarray([float(r[key]) for r in rows], dtype=np.float64)


def summarize(rows: Sequence[Mapping], ttc_cap_s: float = TTC_CAP_S) -> dict:
    """Counts and the five metrics of a set of episodes (dicts with collided, passed, pass_time_s,
    min_distance_m, min_ttc_s)."""
    collided = column(rows, "collided").astype(bool)
    ok = ~collided
    reached = column(rows, "passed").astype(bool) & ok  # a collision on the goal line is a collision
    dist = column(rows, "min_distance_m")
    ttc = np.minimum(column(rows, "min_ttc_s"), ttc_cap_s)
    return {
        "n_episodes": len(rows),
        "n_collided": int(collided.sum()),
        "n_reached_goal": int(reached.sum()),
        "n_timed_out": int((ok & ~reached).sum()),
        "pass_rate": mean_se(ok.astype(float)),
        "collision_rate": mean_se(collided.astype(float)),
        "pass_time_s": mean_se(column(rows, "pass_time_s")[reached]),
        "min_distance_m": mean_se(dist[ok & np.isfinite(dist)]),
        "min_ttc_s": mean_se(ttc[ok]),
        **_lane_and_centre(rows, ok),
    }


def _lane_and_centre(rows: Sequence[Mapping], ok: np.ndarray) -> dict:
    """mean_se of min_centre_distance_m (MD's population), max_y_m and oncoming_lane_s (every run);
    None for a column the rows lack."""
    has = lambda key: all(key in r for r in rows)
    centre = column(rows, "min_centre_distance_m") if has("min_centre_distance_m") else None
    return {
        "min_centre_distance_m": None if centre is None else mean_se(centre[ok & np.isfinite(centre)]),
        **{k: mean_se(column(rows, k)) if has(k) else None for k in ("max_y_m", "oncoming_lane_s")},
    }


def summarize_by_mode(rows: Sequence[Mapping], modes: Sequence[str], pooled_modes: Sequence[str]) -> dict:
    """{mode: summarize(...)} for each mode with episodes, plus ``"all"``: the episodes of
    ``pooled_modes`` (the behaviour modes) pooled, None when the run has none of them."""
    out = {}
    for m in modes:
        sub = [r for r in rows if r["mode"] == m]
        out[m] = summarize(sub) if sub else None
    pool = [r for r in rows if r["mode"] in set(pooled_modes)]
    out[POOLED] = summarize(pool) if pool else None
    return out


def summarize_by_bins(rows: Sequence[Mapping], values: Sequence[float], edges: Sequence[float]) -> list[dict]:
    """``summarize`` of the rows whose value (one per row) falls in each bin [edges[k], edges[k+1]) (the last
    bin closed): [{"lo", "hi", "n", **summary}], None summaries for empty bins."""
    v = np.asarray(values, dtype=float)
    out = []
    for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        inside = (v >= lo) & ((v <= hi) if k == len(edges) - 2 else (v < hi))
        sub = [r for r, i in zip(rows, inside) if i]
        out.append({"lo": lo, "hi": hi, "n": len(sub), **(summarize(sub) if sub else {})})
    return out
