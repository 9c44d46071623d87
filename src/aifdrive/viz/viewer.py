"""The episode page: one self-contained HTML file (``episode.html``) that replays a ``run`` folder step by
step, and for our agent says why it acts (``aifdrive view RUN_DIR``; ``aifdrive run`` writes it).

The page is a small hand-written canvas viewer (``episode_page.html``: its script and style inline, nothing
loaded from the network) fed by one JSON object built here from the run folder: ``trace.csv`` (the world, the
actions, every scalar of the agent's info, the EFE terms among them), ``agent_info.npz`` (particles, plans,
candidates) and ``config.json`` (the world's geometry). Why not Plotly or Bokeh: their inlined scripts alone
are 4.8 MB (plotly.min.js 7.1.0) and 1.6 MB (bokeh and its widgets, 3.9.2) a page, where this page without its
data is 11 kB, and a scene redrawn at each step is a few canvas calls.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

import numpy as np

from aifdrive import io as aio
from aifdrive.agents import explain, preferences
from aifdrive.agents.hypotheses import MANEUVERS, NORMAL
from aifdrive.evaluation import single, trace
from aifdrive.viz.animation import NO_CAP_MPS
from aifdrive.world import render
from aifdrive.world.params import EnvParams

PAGE = "episode.html"
MAX_PARTICLES = 200  # drawn per step (the heaviest z=1 particles): keeps a page of N = 500 a few MB
# what a z=1 particle is drawn as: its belief mode, or the maneuver Hypothesis Injection imagined for it
CATEGORIES = ("standing", "crossing", *MANEUVERS[1:])
_DATA_MARK = "/*EPISODE_DATA*/null"


def _r(x, nd: int = 3):
    """Rounded floats as JSON-ready lists (NaN -> None); the page's numbers need no more digits."""
    a = np.round(np.asarray(x, float), nd)
    return [None if not math.isfinite(v) else v for v in a.tolist()] if a.ndim == 1 else [_r(v, nd) for v in a]


def _world(cfg: dict) -> dict:
    p = EnvParams(**cfg["world"])
    (x0, x1), (y0, y1) = render.view_x_m(p), render.view_y_m(p)
    return {
        "view_x_m": [x0, x1], "view_y_m": [y0, y1],
        "road_y_m": [float(p.road_right_edge_y_m), float(p.road_left_edge_y_m)],
        "lane_line_y_m": float(p.road_right_edge_y_m) + float(p.lane_width_m),
        "occ": [float(p.occ_cx_m), float(p.occ_cy_m), float(p.occ_length_m), float(p.occ_width_m)],
        "ego_size_m": [float(p.ego_length_m), float(p.ego_width_m)],
        "goal_x_m": float(p.goal_x_m), "dt_s": float(p.dt_s),
        "eye_offset_m": [float(p.eye_offset_x_m), float(p.eye_offset_y_m)],
    }  # fmt: skip


def _shadows(cols: dict, p: dict) -> list:
    out = []
    for x, y in zip(cols["ego_x_m"], cols["ego_y_m"]):
        eye = (x + p["eye_offset_m"][0], y + p["eye_offset_m"][1])
        poly = render.shadow_polygon(eye, p["occ"][:2], p["occ"][2:], reach_m=200.0)
        out.append(None if poly is None else _r(poly, 2))
    return out


def _particles(arrays: dict) -> tuple[list, dict]:
    """Per step the drawn particles [x, y, weight, category] (the heaviest ``MAX_PARTICLES`` with z=1) and
    the belief's mode shares over time (absent, standing, crossing)."""
    xy, w, z = arrays["particles_xy"], arrays["particles_weight"], arrays["particles_z"] > 0.5
    crossing = arrays.get("particles_crossing", np.zeros_like(z)).astype(bool)
    maneuver = arrays.get("maneuver", np.full(z.shape, NORMAL))
    cat = np.where(maneuver == NORMAL, crossing.astype(int), maneuver + 1)
    steps = []
    for i in range(len(w)):
        idx = np.flatnonzero(z[i])
        idx = idx[np.argsort(-w[i, idx])][:MAX_PARTICLES]
        idx = idx[np.all(np.isfinite(xy[i, idx]), -1)]  # JSON has no NaN (the belief keeps its means finite)
        steps.append([[round(float(xy[i, j, 0]), 2), round(float(xy[i, j, 1]), 2), round(float(w[i, j]), 5),
                       int(cat[i, j])] for j in idx])
    wz = w * z
    shares = {"absent": _r(1.0 - wz.sum(1)), "standing": _r((wz * ~crossing).sum(1)),
              "crossing": _r((wz * crossing).sum(1))}
    return steps, shares


def page_data(run_dir: Path | str) -> dict:
    """The JSON object the page draws, from a ``run`` folder (``trace.csv``, ``config.json``, and
    ``agent_info.npz`` where the agent has arrays to show)."""
    run_dir = Path(run_dir)
    cfg = json.loads((run_dir / "config.json").read_text())
    rows = trace.read_trace_csv(run_dir / "trace.csv")
    cols = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    npz = run_dir / single.AGENT_ARRAYS
    arrays = {}
    if npz.exists():
        with np.load(npz) as f:
            arrays = dict(f)
    world = _world(cfg)
    s = cfg.get("summary", {})
    data = {
        "meta": {"agent": cfg.get("agent", "?"), "mode": cfg.get("mode", "?"), "ped_mode": s.get("ped_mode"),
                 "seed": cfg.get("seed"), "outcome": s.get("outcome"), "pass_time_s": s.get("pass_time_s")},
        "world": world,
        "n": len(rows),
        "t_s": _r(cols["t_s"], 2),
        "ego": _r(np.stack([cols["ego_x_m"], cols["ego_y_m"]], -1)),
        "speed_mps": _r(cols["ego_vx_mps"], 2),
        "action_mps2": _r(np.stack([cols["action_lon_mps2"], cols["action_lat_mps2"]], -1), 2),
        "ped": [_r([x, y]) if e else None for x, y, e in zip(cols["ped_x_m"], cols["ped_y_m"], cols["ped_exists"])],
        "ped_visible": cols["ped_visible"].astype(int).tolist(),
        "det": [_r([x, y]) if d else None for x, y, d in zip(cols["det_x_m"], cols["det_y_m"], cols["det_seen"])],
        "shadow": _shadows(cols, world),
        "collided": cols["collided"].astype(int).tolist(),
    }  # fmt: skip
    if "planned_xy" in arrays:
        data["plan"] = _r(arrays["planned_xy"], 2)
    if "top_xy" in arrays:
        data["top"] = _r(arrays["top_xy"], 2)
        data["runner_up"] = _r(arrays["runner_up_xy"], 2)
    if "ped_track_xy" in arrays:  # the planning baselines' tracked pedestrian and speed cap
        data["tracked"] = [_r(xy) if t else None for xy, t in zip(arrays["ped_track_xy"], cols["ped_tracked"])]
        data["speed_cap_mps"] = _r(np.where(cols["speed_cap_mps"] >= NO_CAP_MPS, np.nan, cols["speed_cap_mps"]), 2)
    if "particles_xy" in arrays:
        data["particles"], data["shares"] = _particles(arrays)
        data["categories"] = list(CATEGORIES)
        data["belief"] = _r(cols["presence_belief"])
    names = [k for k in preferences.TERMS if f"efe_{k}" in cols]
    if names:
        data["terms"] = names
        data["signs"] = [preferences.TERMS[k] for k in names]
        data["chosen"] = _r(np.stack([cols[f"efe_{k}"] for k in names], -1))
    if names and f"runner_up_efe_{names[0]}" in cols:
        data["runner"] = _r(np.stack([cols[f"runner_up_efe_{k}"] for k in names], -1))
        data["why"] = [
            explain.sentence(cols["action_lon_mps2"][i], {k: cols[f"efe_{k}"][i] for k in names},
                             {k: cols[f"runner_up_efe_{k}"][i] for k in names}, cols["runner_up_lon_mps2"][i],
                             cols["hidden_share"][i])  # fmt: skip
            for i in range(len(rows) - 1)
        ] + ["the final state: not acted on"]
    return data


# headless Chromium on a closed network: without the background-networking flags it keeps trying to reach Google
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync")  # fmt: skip


def chromium_path() -> str | None:
    """The Chromium to drive: ``$AIFDRIVE_CHROMIUM``, else ``chromium`` (or ``chromium-browser``) on the PATH."""
    import os
    import shutil

    return os.environ.get("AIFDRIVE_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(page_path: Path | str, png_path: Path | str, step: int, width_px: int = 1500) -> Path:
    """A PNG of the page at ``step``, taken by headless Chromium through Playwright (``pip install playwright``;
    Chromium from the system, ``chromium_path``)."""
    from playwright.sync_api import sync_playwright

    exe = chromium_path()
    if exe is None:
        raise FileNotFoundError("no Chromium found: apt-get install -y chromium, or set AIFDRIVE_CHROMIUM")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, headless=True, args=list(CHROMIUM_ARGS))
        page = browser.new_page(viewport={"width": width_px, "height": 900})
        page.goto(Path(page_path).resolve().as_uri())
        page.evaluate(f"window.viewer.setStep({int(step)})")
        page.screenshot(path=str(png_path), full_page=True)
        browser.close()
    return Path(png_path)


def write_page(run_dir: Path | str) -> Path:
    """``run_dir/episode.html``: the page with the run's data inlined (atomic write)."""
    run_dir = Path(run_dir)
    html = resources.files("aifdrive.viz").joinpath("episode_page.html").read_text(encoding="utf-8")
    assert _DATA_MARK in html
    blob = json.dumps(page_data(run_dir), separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    return aio.atomic_write_text(run_dir / PAGE, html.replace(_DATA_MARK, blob))
