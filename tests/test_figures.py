"""``aifdrive figures``: the figure functions write PNG + PDF with labelled axes (synthetic episodes, no
JAX), one tiny real batch (``viz.search``) becomes traces and an animation, and the CLI rejects bad input."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from aifdrive.cli import app  # noqa: E402
from aifdrive.agents import registry  # noqa: E402
from aifdrive.evaluation import trace  # noqa: E402
from aifdrive.viz import figures as F  # noqa: E402
from aifdrive.viz import search  # noqa: E402
from aifdrive.world.params import make_params  # noqa: E402

ENV = make_params("random")


def synthetic(outcome="passed", n=60, brake=0.0, belief_decay=0.0, dy=0.0):
    """A trace with the columns the figures read: the ego from (-25, 0) at 10 m/s, a pedestrian at x = 12."""
    t = np.arange(n) * 0.1
    v = np.clip(10.0 - brake * t, 2.0, None)
    x = -25.0 + np.concatenate([[0.0], np.cumsum(v[:-1] * 0.1)])
    ped_y = np.clip(-4.0 + np.maximum(t - 2.0, 0.0) * 2.0, -4.0, 4.0)
    collided = np.zeros(n, int)
    if outcome == "collided":
        collided[-1] = 1
    tr = {
        "t_s": t, "ego_x_m": x, "ego_y_m": dy * np.sin(np.pi * t / t[-1]), "ego_vx_mps": v, "ego_vy_mps": np.zeros(n),
        "speed_mps": v, "ped_exists": np.ones(n, int), "ped_x_m": np.full(n, 12.0), "ped_y_m": ped_y,
        "ped_visible": (t > 2.5).astype(int), "collided": collided, "reached_goal": np.zeros(n, int),
        "distance_m": np.hypot(x - 12.0, ped_y), "presence_belief": np.clip(0.8 - belief_decay * t, 0, 1),
        "outcome": outcome, "t_end_s": float(t[-1]), "min_distance_m": 1.0, "mode": "hesitant", "seed": 0, "label": "",
    }  # fmt: skip
    if outcome == "passed":
        tr["reached_goal"][-1] = 1
    return tr


def assert_written(paths, tmp_path, stem):
    names = sorted(p.name for p in paths)
    assert names == [f"{stem}.pdf", f"{stem}.png"]
    for p in paths:
        assert p.stat().st_size > 1000
    import imageio.v3 as iio

    assert iio.imread(tmp_path / f"{stem}.png").ndim == 3


@pytest.fixture
def saved(monkeypatch):
    """Axis labels and titles of every figure saved (read before it is closed)."""
    seen = []
    orig = F.save

    def spy(fig, stem, dpi=130):
        seen.append({"labels": [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes],
                     "titles": [ax.get_title() for ax in fig.axes]})  # fmt: skip
        return orig(fig, stem, dpi)

    monkeypatch.setattr(F, "save", spy)
    return seen


def test_figure_4_writes_png_pdf_with_units(tmp_path, saved):
    paths = F.figure_4(synthetic(brake=1.5), synthetic("collided", 40, belief_decay=0.3), tmp_path / "figure_4", "t")
    assert_written(paths, tmp_path, "figure_4")
    (xb, yb), (xv, yv) = saved[0]["labels"]
    assert xb == xv == "time [s]" and "B_t(z_p)" in yb and yv == "speed [m/s]"


@pytest.mark.parametrize("fn, values", [(F.figure_5, search.RHO_VALUES), (F.figure_6, search.B0_VALUES)])
def test_sweep_figures(tmp_path, saved, fn, values):
    trs = [synthetic("collided", 40)] + [synthetic(brake=b, dy=1.0 + b) for b in (0.5, 1.0, 2.0)]
    assert_written(fn(trs, values, ENV, tmp_path / "fig", "title"), tmp_path, "fig")
    (xt, yt), (xv, yv) = saved[0]["labels"]
    assert (xt, yt) == ("x position [m]", "y position [m]") and (xv, yv) == ("time [s]", "speed [m/s]")


def test_figure_7_and_1(tmp_path, saved):
    grid = {name: [synthetic(), synthetic("collided", 40)] for name in registry.AGENTS}
    assert_written(F.figure_7(grid, ["early", "late"], ENV, tmp_path / "figure_7"), tmp_path, "figure_7")
    assert len([a for a in saved[0]["labels"] if a[1] or a[0]]) >= 2
    assert saved[0]["titles"] == [registry.TITLES[name] for name in registry.AGENTS]  # one panel per agent, paper order
    assert_written(F.figure_1(synthetic("collided", 40), synthetic(brake=2.0), ENV, tmp_path / "figure_1"), tmp_path, "figure_1")
    assert plt.get_fignums() == []  # every figure is closed


@pytest.fixture(scope="module")
def tiny_traces():
    """Two tiny active-inference episodes (M = N = 8, 12 steps) in one batch."""
    runs = [search.Run("active_inference", s, "sudden_appearance", dict(n_particles=8, n_policies=8, n_elites=2)) for s in (0, 1)]
    return search.run_many(runs, max_steps=12, batch_size=2)


def test_run_many_gives_traces_cut_at_the_episode_end(tiny_traces):
    assert len(tiny_traces) == 2
    for tr in tiny_traces:
        n = len(tr["t_s"])
        assert 1 <= n <= 13 and tr["t_s"][0] == 0 and tr["ego_x_m"][0] == -25
        assert tr["presence_belief"].shape == (n,) and 0 <= tr["presence_belief"].min() <= tr["presence_belief"].max() <= 1
        assert tr["infos"]["particles_xy"].shape == (n, 8, 2)
        assert tr["outcome"] in ("collided", "passed", "timed out") and tr["mode"] == "sudden_appearance"
        assert set(search.quote(tr)) >= {"outcome", "belief_start", "min_speed_mps"}
        # the outcome and closest approach (rollout.metrics) agree with the trace's own columns
        assert tr["outcome"] == trace.outcome_label(bool(tr["collided"][-1]), bool(tr["reached_goal"][-1]))
        assert tr["min_distance_m"] == pytest.approx(float(np.min(tr["distance_m"])), abs=1e-6)
    assert not np.allclose(tiny_traces[0]["ped_x_m"][0], tiny_traces[1]["ped_x_m"][0])  # two seeds, two pedestrians


def test_animation_of_a_tiny_episode(tiny_traces, tmp_path):
    import imageio.v3 as iio

    tr = tiny_traces[0]
    paths = F.animation(tr, make_params("sudden_appearance", max_steps=12), tmp_path)
    gif = tmp_path / "animation.gif"
    assert gif in paths and iio.imread(gif).shape[0] == len(tr["t_s"])


runner = CliRunner()


@pytest.mark.parametrize("args, word", [(["--seed", "-1"], "seed"), (["--search", "0"], "search"),
                                        (["--seed", str(2**32)], "seed")])  # fmt: skip
def test_cli_rejects_bad_input(tmp_path, args, word):
    res = runner.invoke(app, ["figures", "--out", str(tmp_path / "f"), *args])
    assert res.exit_code == 2 and word in res.output
    assert not (tmp_path / "f").exists()  # nothing ran


def test_cli_rejects_a_file_as_out(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    res = runner.invoke(app, ["figures", "--out", str(f)])
    assert res.exit_code == 2 and "directory" in res.output


def test_the_last_row_of_a_full_length_episode_keeps_its_belief(tiny_traces):
    """rollout pads the final state's info with zeros; a trace repeats the step before instead."""
    for tr in tiny_traces:
        if len(tr["t_s"]) == 13:  # ran to max_steps
            assert tr["presence_belief"][-1] == tr["presence_belief"][-2] > 0
            assert np.array_equal(tr["infos"]["particles_xy"][-1], tr["infos"]["particles_xy"][-2])
