"""The paper's figures 1, 4, 5, 6 and 7, and an episode animation: pure functions of traces (dicts of
per-step NumPy columns with trace.csv names, made by ``viz.search.to_trace``), each writing a PNG and a
PDF. Which episode each figure shows is ``viz.search``'s job.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from aifdrive.agents import registry  # noqa: E402
from aifdrive.viz import animation as anim  # noqa: E402
from aifdrive.viz.plots import draw_road  # noqa: E402
from aifdrive.world import render  # noqa: E402
from aifdrive.world.params import MODE_NAMES, EnvParams  # noqa: E402

# the paper's styles: figure 4 blue circles / orange triangles; figures 5-6 blue, light blue, green, tan
SWEEP_STYLES = (("#1f5fbf", "o"), ("#6fb6e8", "^"), ("#2ca02c", "s"), ("#c8a165", "P"))
RESET_STYLES = {"without": ("#1f5fbf", "o"), "with": ("#ff7f0e", "^")}
ZOOM_X_M = (-12.0, 28.0)  # the interaction around the truck (the paper's panels show about -5..15 m)


def save(fig, stem: Path | str, dpi: int = 130) -> list[Path]:
    """``stem.png`` and ``stem.pdf``; closes the figure."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    fig.savefig(paths[0], dpi=dpi)
    fig.savefig(paths[1])
    plt.close(fig)
    return paths


def _end_index(tr: Mapping) -> int:
    return len(tr["t_s"]) - 1


def _event_lines(ax, tr: Mapping, color, text: bool = True) -> None:
    """A dash-dot line at the collision, a dotted one at the goal (the paper's figure 4 / 5 markers)."""
    t_end = float(tr["t_s"][-1])
    if tr["outcome"] == "collided":
        ax.axvline(t_end, color=color, ls="-.", lw=1.2)
        if text:
            ax.text(t_end, 0.98, " collision", transform=ax.get_xaxis_transform(), color=color, fontsize=7, va="top")
    elif tr["outcome"] == "passed":
        ax.axvline(t_end, color=color, ls=":", lw=1.2)
        if text:
            ax.text(t_end, 0.98, " goal", transform=ax.get_xaxis_transform(), color=color, fontsize=7, va="top")


def _markevery(tr: Mapping, every_s: float = 0.5) -> int:
    dt = float(tr["t_s"][1] - tr["t_s"][0]) if len(tr["t_s"]) > 1 else 0.1
    return max(1, int(round(every_s / dt)))


def _closest(tr: Mapping) -> int:
    """Step of the collision, else of the closest approach (where the pedestrian is drawn)."""
    hit = np.flatnonzero(np.asarray(tr["collided"]) > 0)
    return int(hit[0]) if hit.size else int(np.argmin(tr["distance_m"]))


def _top_down(ax, traces: Sequence[Mapping], styles, labels, env: EnvParams, x_range=ZOOM_X_M, ped: bool = True) -> None:
    """Ego centre paths, each pedestrian's lateral path (dotted, same colour) and its position at the
    collision / closest approach (filled dot), collisions marked with a red x."""
    draw_road(ax, env, x_range)
    for tr, (color, marker), label in zip(traces, styles, labels):
        ax.plot(tr["ego_x_m"], tr["ego_y_m"], color=color, lw=1.8, marker=marker, ms=3.5, markevery=_markevery(tr),
                label=f"{label} ({tr['outcome']})")  # fmt: skip
        exists = np.asarray(tr["ped_exists"]) > 0
        if ped and exists.any():
            i = _closest(tr)
            ax.plot(tr["ped_x_m"][exists], tr["ped_y_m"][exists], ls=":", color=color, lw=1.2)
            ax.plot(tr["ped_x_m"][i], tr["ped_y_m"][i], "o", mfc="#e0312f", mec=color, mew=1.5, ms=7)
            ax.plot(tr["ego_x_m"][i], tr["ego_y_m"][i], marker=marker, color=color, ms=7, mfc="white", mew=1.5)
        if tr["outcome"] == "collided":
            i = _closest(tr)
            ax.plot(tr["ped_x_m"][i], tr["ped_y_m"][i], "x", color="red", ms=12, mew=3, zorder=10)
    ax.set_ylim(env.occ_cy_m - env.occ_width_m / 2 - 0.5, env.road_left_edge_y_m + 0.5)
    ax.set_xlabel("x position [m]")
    ax.set_ylabel("y position [m]")


def figure_4(with_reset: Mapping, without_reset: Mapping, stem: Path | str, title: str = "") -> list[Path]:
    """Conditional reset: (a) B_t(z_p) and (b) speed over time, with (orange) and without (blue)."""
    fig, (ax_b, ax_v) = plt.subplots(1, 2, figsize=(10, 3.8))
    for tr, key, label in ((without_reset, "without", "without conditional reset"), (with_reset, "with", "with conditional reset")):
        color, marker = RESET_STYLES[key]
        me = _markevery(tr)
        lab = f"{label} ({tr['outcome']})"
        ax_b.plot(tr["t_s"], tr["presence_belief"], "--", color=color, marker=marker, ms=4, markevery=me, label=lab)
        ax_v.plot(tr["t_s"], tr["speed_mps"], "--", color=color, marker=marker, ms=4, markevery=me, label=lab)
        seen = np.flatnonzero(np.asarray(tr["ped_visible"]) > 0)
        for ax in (ax_b, ax_v):
            _event_lines(ax, tr, color)
            if seen.size:
                ax.axvline(tr["t_s"][seen[0]], color=color, lw=0.8, alpha=0.5)
    ax_b.set_ylim(-0.03, 1.03)
    ax_b.set_ylabel("presence belief $B_t(z_p)$")
    ax_v.set_ylabel("speed [m/s]")
    ax_b.set_title("(a) belief in the pedestrian's existence", fontsize=9)
    ax_v.set_title("(b) speed", fontsize=9)
    for ax in (ax_b, ax_v):
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    ax_b.legend(fontsize=7, loc="lower left")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save(fig, stem)


def sweep_figure(traces: Sequence[Mapping], labels: Sequence[str], env: EnvParams, stem: Path | str,
                 title: str = "") -> list[Path]:  # fmt: skip
    """Figures 5 and 6: (a) top-down trajectories and (b) speed over time, one curve per parameter value."""
    fig = plt.figure(figsize=(10, 7.2))
    ax_t = fig.add_subplot(2, 1, 1)
    styles = SWEEP_STYLES[: len(traces)]
    _top_down(ax_t, traces, styles, labels, env)
    ax_t.set_title("(a) trajectories (ego centre; pedestrian dotted, drawn at the collision / closest approach)", fontsize=9)
    ax_t.legend(fontsize=7, loc="lower right", ncol=2)
    ax_v = fig.add_subplot(2, 1, 2)
    for tr, (color, marker), label in zip(traces, styles, labels):
        ax_v.plot(tr["t_s"], tr["speed_mps"], color=color, marker=marker, ms=4, markevery=_markevery(tr), label=label)
        _event_lines(ax_v, tr, color)
    ax_v.set_xlabel("time [s]")
    ax_v.set_ylabel("speed [m/s]")
    ax_v.set_title("(b) speed profile", fontsize=9)
    ax_v.grid(alpha=0.3)
    ax_v.legend(fontsize=7, loc="lower right", ncol=len(traces))
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save(fig, stem)


def figure_5(traces: Sequence[Mapping], rho_values: Sequence[float], env: EnvParams, stem, title: str = "") -> list[Path]:
    return sweep_figure(traces, [rf"$\rho_H$={v:g}" for v in rho_values], env, stem, title)


def figure_6(traces: Sequence[Mapping], b0_values: Sequence[float], env: EnvParams, stem, title: str = "") -> list[Path]:
    return sweep_figure(traces, [rf"$B_0(z_p)$={v:g}" for v in b0_values], env, stem, title)


EARLY_LATE_STYLES = (("#e8b10e", "o"), ("#1f5fbf", "^"))  # the paper: yellow early, blue late


def figure_7(grid: Mapping[str, Sequence[Mapping]], case_labels: Sequence[str], env: EnvParams, stem,
             title: str = "") -> list[Path]:  # fmt: skip
    """2 x 2: per agent, the trajectories for an early- and a late-appearing pedestrian."""
    fig, axes = plt.subplots(2, 2, figsize=(12, 5.6), sharex=True, sharey=True)
    for ax, (name, traces) in zip(axes.ravel(), grid.items()):
        _top_down(ax, traces, EARLY_LATE_STYLES, case_labels, env)
        ax.set_title(registry.TITLES.get(name, name), fontsize=10)
        ax.legend(fontsize=6.5, loc="lower right")
    for ax in axes[0]:
        ax.set_xlabel("")
    for ax in axes[:, 1]:
        ax.set_ylabel("")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save(fig, stem)


def figure_1(reactive: Mapping, proactive: Mapping, env: EnvParams, stem, title: str = "") -> list[Path]:
    """(a) reactive, (b) proactive in the same episode: ego positions every 0.5 s coloured by speed."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.4), sharex=True)
    vmax = max(float(np.max(reactive["speed_mps"])), float(np.max(proactive["speed_mps"])))
    sc = None
    for ax, tr, name in ((axes[0], reactive, "(a) reactive"), (axes[1], proactive, "(b) proactive (active inference)")):
        _top_down(ax, [tr], [("0.3", "")], ["ego"], env)
        me = _markevery(tr)
        sc = ax.scatter(tr["ego_x_m"][::me], tr["ego_y_m"][::me], c=tr["speed_mps"][::me], cmap="viridis", vmin=0.0,
                        vmax=vmax, s=28, zorder=6, edgecolors="k", linewidths=0.4)  # fmt: skip
        v_min = float(np.min(tr["speed_mps"]))
        ax.set_title(f"{name}: {tr['outcome']} at t = {tr['t_end_s']:.1f} s, minimum speed {v_min:.1f} m/s, "
                     f"closest approach {tr['min_distance_m']:.2f} m", fontsize=9)  # fmt: skip
        ax.legend(fontsize=7, loc="lower right")
    axes[0].set_xlabel("")
    fig.colorbar(sc, ax=list(axes), label="ego speed [m/s] (dots every 0.5 s)", shrink=0.85)
    fig.suptitle(title, fontsize=9)
    return save(fig, stem)


def animation(tr: Mapping, env: EnvParams, out_dir: Path | str, name: str = "animation") -> list[Path]:
    """GIF (and MP4 where imageio-ffmpeg is installed) of one active-inference episode, drawn by
    ``viz.animation``: particles coloured by weight (hidden vs visible), the truck's shadow, the plan and
    the B_t(z_p) gauge."""
    if tr.get("mode") in MODE_NAMES:  # the caption names the mode drawn, not "random"
        env = env.replace(mode=tr["mode"])
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{name}.gif"] + ([out_dir / f"{name}.mp4"] if render.has_mp4_support() else [])
    return anim.write_animations(paths, tr["states"], tr["infos"], env)
