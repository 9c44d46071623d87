"""Static figures of episodes: top-down trajectory, speed and presence belief over time."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from aifdrive.world import scenario  # noqa: E402
from aifdrive.world.params import EnvParams  # noqa: E402


def draw_road(ax, env: EnvParams, x_range=(-30.0, 45.0)) -> None:
    """Road edges, lane line, truck and goal line on a top-down axis [m]."""
    x0, x1 = x_range
    lane_top = float(scenario.lane_line_y_m(env))
    ax.axhspan(env.road_right_edge_y_m, env.road_left_edge_y_m, color="0.92", zorder=0)
    for y, style in ((env.road_right_edge_y_m, "-"), (env.road_left_edge_y_m, "-"), (lane_top, "--")):
        ax.plot([x0, x1], [y, y], style, color="0.5", lw=1, zorder=1)
    ax.add_patch(plt.Rectangle((env.occ_cx_m - env.occ_length_m / 2, env.occ_cy_m - env.occ_width_m / 2),
                               env.occ_length_m, env.occ_width_m, color="0.35", zorder=2, label="truck"))  # fmt: skip
    ax.axvline(env.goal_x_m, color="green", lw=1, ls=":", zorder=1)
    ax.set_xlim(x0, x1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def episode_figure(trace: dict, env: EnvParams, path: Path | str, title: str = "") -> None:
    """PNG of one episode: trajectory (top), speed and B_t(z_p) over time (bottom).

    ``trace`` holds per-step arrays: t_s, ego_x_m, ego_y_m, ego_vx_mps, ego_vy_mps, ped_x_m, ped_y_m,
    ped_exists, collided, and optionally presence_belief (else action_lon_mps2 / action_lat_mps2 are drawn
    in its place, when given).
    """
    t = np.asarray(trace["t_s"])
    fig = plt.figure(figsize=(9, 6.5))
    ax_traj = fig.add_subplot(2, 1, 1)
    draw_road(ax_traj, env)
    ax_traj.plot(trace["ego_x_m"], trace["ego_y_m"], color="tab:blue", lw=2, label="ego centre")
    if np.any(np.asarray(trace["ped_exists"]) > 0):
        ax_traj.plot(trace["ped_x_m"], trace["ped_y_m"], color="tab:red", lw=2, label="pedestrian")
    hit = np.flatnonzero(np.asarray(trace["collided"]) > 0)
    if hit.size:
        i = hit[0]
        ax_traj.plot(trace["ego_x_m"][i], trace["ego_y_m"][i], "x", color="red", ms=12, mew=3, label="collision")
    ax_traj.set_ylim(env.occ_cy_m - env.occ_width_m / 2 - 0.5, env.road_left_edge_y_m + 0.5)
    ax_traj.legend(loc="upper left", fontsize=8, ncol=4)
    ax_traj.set_title(title)

    ax_v = fig.add_subplot(2, 2, 3)
    speed = np.hypot(trace["ego_vx_mps"], trace["ego_vy_mps"])
    ax_v.plot(t, speed, color="tab:blue")
    ax_v.set_xlabel("time [s]")
    ax_v.set_ylabel("speed [m/s]")
    ax_v.grid(alpha=0.3)
    ax_b = fig.add_subplot(2, 2, 4)
    seen = np.asarray(trace.get("ped_visible", np.zeros_like(t))) > 0
    if "presence_belief" not in trace and "action_lon_mps2" in trace:  # an agent without a belief: its actions
        acted = slice(0, max(len(t) - 1, 1))  # no action is taken in the final state
        ax_b.plot(t[acted], np.asarray(trace["action_lon_mps2"])[acted], color="tab:green", label="longitudinal")
        ax_b.plot(t[acted], np.asarray(trace["action_lat_mps2"])[acted], color="tab:purple", ls="--", label="lateral")
        ax_b.set_ylabel("action [m/s$^2$]")
    else:
        if "presence_belief" in trace:
            ax_b.plot(t, trace["presence_belief"], color="tab:orange")
        ax_b.set_ylim(-0.02, 1.02)
        ax_b.set_ylabel("presence belief $B_t(z_p)$")
    if seen.any():
        ax_b.axvline(t[np.argmax(seen)], color="0.4", ls="--", lw=1, label="pedestrian seen")
    if ax_b.get_legend_handles_labels()[0]:
        ax_b.legend(fontsize=8)
    ax_b.set_xlabel("time [s]")
    ax_b.grid(alpha=0.3)
    for ax in (ax_v, ax_b):
        if hit.size:
            ax.axvline(t[hit[0]], color="red", lw=1, label="collision")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
