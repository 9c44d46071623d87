"""An agent's episode drawn over the world's picture: belief particles (sized by weight, coloured by
predicted visibility), the planned ego path and the presence-belief gauge B_t(z_p); and the animation of
a whole episode.

The overlay's artists are made once per world canvas (``render.canvas``) and drawn in the world's own
blit: the particles and plan between the truck and the ego, the gauge after the caption. A frame with an
overlay is the world's frame with these drawn in, so ``render_frame(state, params)`` without one equals
``render.render_frame(state, params)``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from aifdrive.world import render, scenario
from aifdrive.world.params import EnvParams

_P_SEEN, _P_HIDDEN, _PLAN = "#ff9f1c", "#a45de2", "#1ce0d0"


@dataclass(frozen=True)
class Overlay:
    """What to draw over one frame. Shapes: particles_xy (N, 2) [m]; particles_w (N,) weights (any
    positive scale, or log-weights with ``log_weights=True``); particles_visible (N,) bool, the particle's
    predicted visibility (drawn in two colours); plan_xy (T, 2) [m] planned ego centre positions; belief:
    B_t(z_p) in [0, 1]; caption: a line of text under the world's caption."""

    particles_xy: Any = None
    particles_w: Any = None
    particles_visible: Any = None
    log_weights: bool = False
    plan_xy: Any = None
    belief: Any = None
    caption: str | None = None

    @classmethod
    def coerce(cls, overlay: "Overlay | Mapping | None") -> "Overlay":
        if overlay is None:
            return cls()
        if isinstance(overlay, cls):
            return overlay
        names = {f.name for f in fields(cls)}
        unknown = set(overlay) - names
        if unknown:
            raise ValueError(f"unknown overlay fields {sorted(unknown)}; allowed: {sorted(names)}")
        return cls(**dict(overlay))


class _Layer:
    """The overlay's artists on one world canvas, made once (animated: only blitted, never in the
    canvas's background); ``update`` moves them."""

    def __init__(self, canvas: render.Canvas):
        from matplotlib.patches import Rectangle

        ax, fig = canvas.ax, canvas.fig
        (self.plan,) = ax.plot([], [], color=_PLAN, lw=1.8, marker="o", ms=2.0, zorder=6)
        self.particles = ax.scatter([], [], s=[], zorder=7, linewidths=0)
        # the gauge sits on the right of the header strip, in figure coordinates
        tf, height_px = fig.transFigure, canvas.height_px
        y_mid, g_h = 1 - 0.5 * render.HEADER_PX / height_px, 0.55 * render.HEADER_PX / height_px
        g_x, g_w = 0.80, 0.19
        self.gauge_bar = Rectangle((g_x, y_mid - g_h / 2), 0.0, g_h, transform=tf, color=_P_HIDDEN, lw=0)
        self.gauge_frame = Rectangle((g_x, y_mid - g_h / 2), g_w, g_h, transform=tf, fc="none", ec="black", lw=0.8)
        self.gauge_text = fig.text(g_x + g_w / 2, y_mid, "", ha="center", va="center", fontsize=8)
        self._gauge_w = g_w
        for a in (self.gauge_bar, self.gauge_frame):
            fig.add_artist(a)
        self.under_ego = [self.plan, self.particles]
        self.header = [self.gauge_bar, self.gauge_frame, self.gauge_text]
        for a in self.under_ego + self.header:
            a.set_animated(True)

    def update(self, o: Overlay) -> None:
        if o.plan_xy is not None and np.size(o.plan_xy):
            plan = np.asarray(o.plan_xy, float).reshape(-1, 2)
            self.plan.set_data(plan[:, 0], plan[:, 1])
        else:
            self.plan.set_data([], [])
        if o.particles_xy is not None and np.size(o.particles_xy):
            xy = np.asarray(o.particles_xy, float).reshape(-1, 2)
            w = np.ones(len(xy)) if o.particles_w is None else np.asarray(o.particles_w, float).reshape(-1)
            if o.log_weights:
                w = np.exp(w - np.max(w))
            w = np.where(np.isfinite(w), np.maximum(w, 0.0), 0.0)
            vis = np.zeros(len(xy), bool) if o.particles_visible is None else np.asarray(o.particles_visible, bool)
            vis = vis.reshape(-1)
            self.particles.set_offsets(xy)
            self.particles.set_sizes(3.0 + 45.0 * w / max(w.max(), 1e-12))
            self.particles.set_facecolors(np.where(vis[:, None], _rgba(_P_SEEN, 0.8), _rgba(_P_HIDDEN, 0.8)))
        else:
            self.particles.set_offsets(np.zeros((0, 2)))
            self.particles.set_sizes([])
        for a in self.header:
            a.set_visible(o.belief is not None)
        if o.belief is not None:
            b = float(np.clip(np.asarray(o.belief, float), 0.0, 1.0))
            self.gauge_bar.set_width(b * self._gauge_w)
            self.gauge_text.set_text(f"B(z_p) = {b:.2f}")


def _rgba(color: str, alpha: float) -> np.ndarray:
    from matplotlib.colors import to_rgba

    return np.array(to_rgba(color, alpha))


# one layer per canvas, gone with it when the world drops a canvas
_LAYERS: "weakref.WeakKeyDictionary[render.Canvas, _Layer]" = weakref.WeakKeyDictionary()


def render_frame(state, params: EnvParams, overlay: Overlay | Mapping | None = None) -> np.ndarray:
    """The world's picture of ``state`` (one unbatched ``EnvState``) with ``overlay`` drawn in.
    Returns uint8 (H, W, 3)."""
    o = Overlay.coerce(overlay)
    canvas = render.canvas(params)
    if canvas not in _LAYERS:
        _LAYERS[canvas] = _Layer(canvas)
    layer = _LAYERS[canvas]
    layer.update(o)
    return canvas.draw(state, params, note=o.caption, under_ego=layer.under_ego, header=layer.header)


def agent_overlay(state, info: Mapping, env: EnvParams) -> Overlay | None:
    """The overlay of one step of an agent, from what its info has. With a particle belief (active
    inference): particles weighted by weight x presence, seen when present and visible from the ego's eye,
    the plan and B_t. A planner without a belief (reactive, rule-based): the plan, the pedestrian it
    tracks (while it sees it) and the rule's speed cap where one holds. None for an agent with neither
    (PPO-LSTM)."""
    if "particles_xy" not in info:
        return _planner_overlay(info) if "planned_xy" in info else None
    pxy = jnp.asarray(info["particles_xy"])
    z = np.asarray(info["particles_z"])
    vis = np.asarray(scenario.visible(jnp.asarray(state.ego_xy_m), pxy, env)) & (z > 0)
    return Overlay(particles_xy=np.asarray(pxy), particles_w=np.asarray(info["particles_weight"]) * z,
                   particles_visible=vis, plan_xy=np.asarray(info["planned_xy"]),
                   belief=float(info["presence_belief"]))  # fmt: skip


NO_CAP_MPS = 1e3  # the reactive agent's info reports "no speed cap" as this


def _planner_overlay(info: Mapping) -> Overlay:
    tracked = bool(np.asarray(info.get("ped_tracked", False)))
    cap = float(np.asarray(info.get("speed_cap_mps", NO_CAP_MPS)))
    return Overlay(particles_xy=np.asarray(info["ped_track_xy"]).reshape(1, 2) if tracked else None,
                   particles_visible=np.ones(1, bool), plan_xy=np.asarray(info["planned_xy"]),
                   caption=f"speed cap {cap:.1f} m/s" if cap < NO_CAP_MPS else None)  # fmt: skip


def episode_frames(states, infos: Mapping, env: EnvParams) -> list[np.ndarray]:
    """One frame per step of an agent episode: stacked ``EnvState`` (n, ...) and agent info (n, ...)."""
    out = []
    for i in range(len(np.asarray(states.step))):
        s = render.index_states(states, i)
        info = jax.tree.map(lambda a: np.asarray(a)[i], dict(infos))
        out.append(render_frame(s, env, agent_overlay(s, info, env)))
    return out


def write_animations(paths: Sequence[Path | str], states, infos: Mapping, env: EnvParams) -> list[Path]:
    """The episode's frames (drawn once) written to each path (``.gif`` or ``.mp4``), in real time."""
    frames = episode_frames(states, infos, env)
    return [render.write_animation(p, frames, fps=1.0 / float(env.dt_s)) for p in paths]
