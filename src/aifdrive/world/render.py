"""Top-down picture of one scene: road, truck, the truck's shadow from the driver's eye, ego, pedestrian.

``render_frame(state, params) -> uint8 (H, W, 3)``. Drawing uses one matplotlib Agg figure per road
geometry (``canvas(params)``), built once and reused: each call only moves the artists, so an episode
GIF can be drawn step by step. No pyplot, so the global backend is never touched. ``Canvas.draw`` also
draws artists a caller made on its axes or header (``aifdrive.viz.animation`` draws an agent's belief
and plan that way), so the world never learns what an agent is. ``write_animation`` writes frames to a
GIF, or to an MP4 when imageio-ffmpeg is installed.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

# picture width; the height follows from the window of the road shown, at equal scale in x and y
WIDTH_PX, DPI = 960, 100
HEADER_PX = 40  # strip above the map for the caption (and any header a caller draws)

_ROAD, _VERGE, _MARK = "#5a5d63", "#c9c3a6", "#f4f4f4"
_TRUCK, _SHADOW, _EGO, _PED = "#8c5a2b", "#20232a", "#2f6fdf", "#e0312f"


def view_x_m(params) -> tuple[float, float]:
    """Longitudinal window [m]: from behind the ego's start to past the goal line ((-30, 45) by default)."""
    lo = min(float(params.ego_x0_m), float(params.occ_cx_m) - 0.5 * float(params.occ_length_m)) - 5.0
    hi = max(float(params.goal_x_m), float(params.occ_cx_m) + 0.5 * float(params.occ_length_m)) + 5.0
    return lo, hi


def view_y_m(params) -> tuple[float, float]:
    """Lateral window [m]: from below the truck to above the far road edge."""
    lo = min(float(params.occ_cy_m) - 0.5 * float(params.occ_width_m), float(params.road_right_edge_y_m)) - 1.5
    hi = float(params.road_left_edge_y_m) + 1.75
    return lo, hi


def frame_size(params) -> tuple[int, int]:
    """(height, width) [px] of a frame: 960 wide, the map at equal scale (even height, as video codecs need)."""
    (x0, x1), (y0, y1) = view_x_m(params), view_y_m(params)
    map_px = 2 * int(round(WIDTH_PX * (y1 - y0) / (x1 - x0) / 2))
    return map_px + HEADER_PX, WIDTH_PX


def shadow_polygon(eye_xy, occ_center_xy, occ_size_xy, reach_m: float = 300.0) -> np.ndarray | None:
    """The truck's shadow seen from ``eye_xy``: the two silhouette corners and their rays pushed out to
    ``reach_m``. Shape (4, 2), or None when the eye is inside the truck. Together with the truck itself
    it is exactly the set of points ``is_visible`` calls hidden."""
    eye = np.asarray(eye_xy, float)
    c = np.asarray(occ_center_xy, float)
    h = 0.5 * np.asarray(occ_size_xy, float)
    if np.all(np.abs(eye - c) <= h):
        return None
    corners = c + h * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    rel = corners - eye
    ref = c - eye
    # angle of each corner around the eye, measured from the direction of the truck's centre (no wrap-around)
    ang = np.arctan2(ref[0] * rel[:, 1] - ref[1] * rel[:, 0], rel @ ref)
    a, b = corners[np.argmin(ang)], corners[np.argmax(ang)]
    unit = lambda v: v / max(np.linalg.norm(v), 1e-9)
    return np.array([a, a + reach_m * unit(a - eye), b + reach_m * unit(b - eye), b])


def _box_xy(center_xy, size_xy) -> np.ndarray:
    """Corners (4, 2) of an axis-aligned box."""
    c, h = np.asarray(center_xy, float), 0.5 * np.asarray(size_xy, float)
    return c + h * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)


def _geometry_key(params) -> tuple:
    names = ("ego_x0_m", "road_right_edge_y_m", "road_left_edge_y_m", "lane_width_m", "goal_x_m", "occ_cx_m", "occ_cy_m",
             "occ_length_m", "occ_width_m", "ego_length_m", "ego_width_m")  # fmt: skip
    return tuple(float(getattr(params, n)) for n in names)


class Canvas:
    """A figure with every artist made once; ``draw`` moves them and returns the pixels.

    ``ax`` (the map, in metres) and ``fig`` (figure coordinates; the header strip is the top
    ``HEADER_PX`` of ``height_px``) are where a caller adds its own artists for ``draw``."""

    def __init__(self, params):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Polygon, Rectangle

        p = params
        height_px, width_px = frame_size(p)
        self.height_px = height_px
        self.fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI)
        self.canvas = FigureCanvasAgg(self.fig)
        self.fig.patch.set_facecolor("white")
        ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0 - HEADER_PX / height_px))
        (x0, x1), (y0, y1) = view_x_m(p), view_y_m(p)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_axis_off()
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=_VERGE, zorder=0))
        right, left = float(p.road_right_edge_y_m), float(p.road_left_edge_y_m)
        ax.add_patch(Rectangle((x0, right), x1 - x0, left - right, color=_ROAD, zorder=1))
        for y in (right, left):  # road edges
            ax.axhline(y, color=_MARK, lw=1.6, zorder=2)
        y = right + float(p.lane_width_m)
        while y < left - 1e-6:  # lane dividers
            ax.axhline(y, color=_MARK, lw=1.2, ls=(0, (6, 6)), zorder=2)
            y += float(p.lane_width_m)
        ax.plot([p.goal_x_m] * 2, [right, left], color="#19c05a", lw=3, zorder=2)
        ax.text(float(p.goal_x_m) + 0.6, left - 0.4, "goal", color="white", fontsize=8, va="top", zorder=2)
        self.shadow = Polygon(np.zeros((4, 2)), closed=True, color=_SHADOW, alpha=0.28, lw=0, zorder=3)
        ax.add_patch(self.shadow)
        occ_c, occ_s = (p.occ_cx_m, p.occ_cy_m), (p.occ_length_m, p.occ_width_m)
        self.truck = Polygon(_box_xy(occ_c, occ_s), closed=True, fc=_TRUCK, ec="#4a2e12", lw=1.2, zorder=4)
        ax.add_patch(self.truck)
        self.truck_label = ax.text(float(p.occ_cx_m), float(p.occ_cy_m), "truck", color="white", fontsize=8,
                                   ha="center", va="center", zorder=5)  # fmt: skip
        # dynamic artists are "animated": the full draw skips them, so the static scene is drawn once and
        # each frame only restores it and draws these on top (blitting)
        self.ego = Polygon(np.zeros((4, 2)), closed=True, fc=_EGO, ec="#0d2f6e", lw=1.2, zorder=8)
        ax.add_patch(self.ego)
        (self.eye,) = ax.plot([], [], "o", color="white", ms=2.5, zorder=9)
        (self.ped,) = ax.plot([], [], "o", ms=7, mfc=_PED, mec="#7a0d0c", zorder=10)
        (self.crash,) = ax.plot([], [], "x", color="yellow", ms=14, mew=3, zorder=11)
        self.ax = ax
        y_mid = 1 - 0.5 * HEADER_PX / height_px
        self.caption = self.fig.text(0.008, y_mid, "", fontsize=9, va="center", family="monospace")
        # in drawing order: the truck goes over its own shadow; a caller's map artists go under the ego
        self.under = [self.shadow, self.truck, self.truck_label]
        self.over = [self.ego, self.eye, self.ped, self.crash]
        for a in self.under + self.over + [self.caption]:
            a.set_animated(True)
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(self.fig.bbox)

    def draw(self, state, params, *, note: str | None = None, under_ego: Sequence = (),
             header: Sequence = ()) -> np.ndarray:  # fmt: skip
        """The picture of ``state`` (one unbatched ``EnvState``), uint8 (H, W, 3). ``note``: a line under
        the caption; ``under_ego``: animated artists of ``ax``, drawn over the truck and under the ego;
        ``header``: animated artists of ``fig``, drawn after the caption."""
        s, p = _scene(state), params
        eye = s["ego_xy"] + np.array([float(p.eye_offset_x_m), float(p.eye_offset_y_m)])
        poly = shadow_polygon(eye, (p.occ_cx_m, p.occ_cy_m), (p.occ_length_m, p.occ_width_m))
        self.shadow.set_visible(poly is not None)
        if poly is not None:
            self.shadow.set_xy(poly)
        self.ego.set_xy(_box_xy(s["ego_xy"], (p.ego_length_m, p.ego_width_m)))
        self.ego.set_edgecolor("#ffdd00" if s["collided"] else "#0d2f6e")
        self.eye.set_data([eye[0]], [eye[1]])
        if s["ped_exists"]:
            # a hidden pedestrian is drawn ghosted: the viewer knows where it is, the driver does not
            seen = s["ped_visible"]
            self.ped.set_data([s["ped_xy"][0]], [s["ped_xy"][1]])
            self.ped.set_alpha(1.0 if seen else 0.35)
            self.ped.set_markeredgewidth(1.0 if seen else 1.4)
            self.ped.set_visible(True)
        else:
            self.ped.set_visible(False)
        self.crash.set_data(*([[s["ped_xy"][0]], [s["ped_xy"][1]]] if s["collided"] else [[], []]))
        caption = _caption(s, p)
        self.caption.set_text(caption if note is None else f"{caption}\n{note}")
        self.canvas.restore_region(self.background)
        for a in (*self.under, *under_ego, *self.over):
            self.ax.draw_artist(a)
        for a in (self.caption, *header):
            self.fig.draw_artist(a)
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()


_CANVASES: dict[tuple, Canvas] = {}


def canvas(params) -> Canvas:
    """The canvas of this road geometry (made on first use; the last four geometries are kept)."""
    key = _geometry_key(params)
    if key not in _CANVASES:
        if len(_CANVASES) >= 4:  # a sweep over geometries should not pile up figures
            _CANVASES.pop(next(iter(_CANVASES)))
        _CANVASES[key] = Canvas(params)
    return _CANVASES[key]


def _scene(state) -> dict:
    """The few numbers a frame needs, as NumPy, from an ``EnvState`` of JAX or NumPy arrays."""
    ped = state.ped
    return {
        "ego_xy": np.asarray(state.ego_xy_m, float),
        "ego_v": np.asarray(state.ego_v_mps, float),
        "ped_xy": np.array([float(ped.x_m), float(ped.y_m)]),
        "ped_exists": bool(ped.exists),
        "ped_visible": bool(state.ped_visible),
        "collided": bool(state.collided),
        "reached_goal": bool(state.reached_goal),
        "t_s": None if state.step is None else int(state.step),
    }


def _caption(s: dict, params) -> str:
    from aifdrive.world.params import MODE_NAMES

    t = "" if s["t_s"] is None else f"t={s['t_s'] * float(params.dt_s):5.1f} s  "
    mode = MODE_NAMES[int(params.mode)] if isinstance(params.mode, (int, np.integer)) else "?"
    ped = "none" if not s["ped_exists"] else ("visible" if s["ped_visible"] else "hidden")
    status = "  COLLISION" if s["collided"] else ("  goal reached" if s["reached_goal"] else "")
    return f"{t}v={np.hypot(*s['ego_v']):5.2f} m/s  mode={mode}  pedestrian={ped}{status}"


def render_frame(state, params) -> np.ndarray:
    """One top-down picture of ``state`` (a single, unbatched ``EnvState``). Returns uint8 (H, W, 3)."""
    return canvas(params).draw(state, params)


def index_states(states, i: int):
    """Step ``i`` of a stacked (time-major) ``EnvState`` pytree, as NumPy."""
    import jax

    return jax.tree.map(lambda a: np.asarray(a)[i], states)


def render_frames(states, params, n_frames: int | None = None) -> list[np.ndarray]:
    """Frames of a stacked (time-major) ``EnvState``: the first ``n_frames`` steps (all when None)."""
    import jax

    host = jax.tree.map(np.asarray, states)
    n = len(host.step) if n_frames is None else n_frames
    return [render_frame(index_states(host, i), params) for i in range(n)]


def has_mp4_support() -> bool:
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def write_animation(path: str | os.PathLike, frames: Sequence[np.ndarray], fps: float = 10.0) -> Path:
    """Write frames (each uint8 (H, W, 3)) to ``.gif`` or ``.mp4`` (needs imageio-ffmpeg: ``pip install
    -e ".[video]"``), atomically: a reader never sees half a file."""
    import imageio.v2 as iio2
    import imageio.v3 as iio

    path = Path(path)
    if len(frames) == 0:
        raise ValueError("write_animation needs at least one frame")
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animation path must end in .gif or .mp4; got {path.name!r}")
    if suffix == ".mp4" and not has_mp4_support():
        raise RuntimeError('writing .mp4 needs imageio-ffmpeg: pip install -e ".[video]" (or write a .gif)')
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{suffix}")
    try:
        if suffix == ".gif":
            iio.imwrite(tmp, np.stack(frames), extension=".gif", duration=int(round(1000 / fps)), loop=0)
        else:
            with warnings.catch_warnings():  # ffmpeg is a fork+exec child: JAX's fork warning does not apply
                warnings.simplefilter("ignore", RuntimeWarning)
                iio2.mimwrite(tmp, list(frames), format="FFMPEG", fps=fps, macro_block_size=1)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
