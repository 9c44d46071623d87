"""An agent's overlay on the world's picture: it draws, leaves the world's frame alone, costs a little
more than a plain frame, and an agent episode becomes frames and an animation."""

import time

import imageio.v3 as iio
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.evaluation import simulate as sim
from aifdrive.viz import animation
from aifdrive.world import make_params, render, scenario

P = make_params("sudden_stop")


@pytest.fixture(scope="module")
def states():
    """A cruise episode (stacked, NumPy), stepped by the jitted world that test_cli_simulate shares."""
    return sim.cruise_episode(0, P)


def _state(states, i):
    return render.index_states(states, i)


def _overlay(seed=0):
    rng = np.random.default_rng(seed)
    return {"particles_xy": rng.normal([12, -4], 1.0, (100, 2)), "particles_w": rng.uniform(size=100),
            "particles_visible": rng.uniform(size=100) > 0.5, "plan_xy": np.c_[np.linspace(-15, 10, 40), np.zeros(40)],
            "belief": 0.8, "caption": "active inference"}  # fmt: skip


def test_overlays_draw_and_bad_keys_are_refused(states):
    s = _state(states, 10)
    plain = render.render_frame(s, P)
    np.testing.assert_array_equal(animation.render_frame(s, P), plain)  # no overlay: the world's frame
    extras = _overlay()
    busy = animation.render_frame(s, P, extras)
    assert busy.shape == plain.shape and busy.dtype == np.uint8
    assert (busy != plain).any(axis=-1).mean() > 0.01
    np.testing.assert_array_equal(busy, animation.render_frame(s, P, animation.Overlay(**extras)))
    logw = animation.render_frame(s, P, {**extras, "particles_w": np.log(extras["particles_w"]), "log_weights": True})
    np.testing.assert_array_equal(busy, logw)
    # each part draws something of its own
    for key in ("particles_xy", "plan_xy", "belief", "caption"):
        less = animation.render_frame(s, P, {k: v for k, v in extras.items() if k != key})
        assert (less != busy).any(), key
    # the overlay does not stick to the next frame, with or without an overlay
    np.testing.assert_array_equal(render.render_frame(s, P), plain)
    np.testing.assert_array_equal(animation.render_frame(s, P, None), plain)
    with pytest.raises(ValueError, match="unknown overlay fields"):
        animation.render_frame(s, P, {"particle_xy": np.zeros((3, 2))})


def test_the_overlay_goes_with_the_canvas_it_is_drawn_on(states):
    s = _state(states, 0)
    for goal_x_m in (41.0, 42.0, 43.0, 44.0, 46.0):  # more geometries than the world keeps canvases
        animation.render_frame(s, P.replace(goal_x_m=goal_x_m), {"belief": 0.5})
    assert len(animation._LAYERS) <= 4
    np.testing.assert_array_equal(animation.render_frame(s, P), render.render_frame(s, P))


def test_an_overlay_costs_at_most_a_few_plain_frames(states):
    """Relative, so a busy machine slows both alike: the overlay is blitted with the world's artists (a
    full redraw per frame would cost several plain frames)."""
    ss = [_state(states, i) for i in range(10)]
    extras = {"belief": 0.5, "plan_xy": np.zeros((40, 2)), **_overlay()}
    animation.render_frame(ss[0], P, extras)

    def per_frame(draw):
        t0 = time.perf_counter()
        for s in ss:
            draw(s)
        return (time.perf_counter() - t0) / len(ss)

    plain, busy = [], []
    for _ in range(3):  # interleaved, best of three
        plain.append(per_frame(lambda s: render.render_frame(s, P)))
        busy.append(per_frame(lambda s: animation.render_frame(s, P, extras)))
    assert min(busy) < 3.0 * min(plain), (min(busy), min(plain))


def _agent_infos(states, n_particles=6):
    """Agent info (n, ...) shaped like active inference's: particles around the crossing, some absent."""
    n = len(states.step)
    rng = np.random.default_rng(1)
    xy = rng.normal([10.0, -2.0], 3.0, (n, n_particles, 2)).astype(np.float32)
    return {"particles_xy": xy, "particles_weight": rng.uniform(size=(n, n_particles)).astype(np.float32),
            "particles_z": (rng.uniform(size=(n, n_particles)) > 0.3).astype(np.int32),
            "planned_xy": np.zeros((n, 40, 2), np.float32), "presence_belief": np.linspace(0.8, 0.2, n).astype(np.float32)}  # fmt: skip


def test_agent_overlay_colours_a_particle_seen_when_present_and_visible(states):
    infos = _agent_infos(states)
    s = _state(states, 5)
    info = {k: v[5] for k, v in infos.items()}
    o = animation.agent_overlay(s, info, P)
    seen = np.asarray(scenario.visible(jnp.asarray(s.ego_xy_m), jnp.asarray(info["particles_xy"]), P))
    np.testing.assert_array_equal(o.particles_visible, seen & (info["particles_z"] > 0))
    np.testing.assert_array_equal(o.particles_w, info["particles_weight"] * info["particles_z"])  # absent: weight 0
    assert o.belief == pytest.approx(float(info["presence_belief"]))
    assert animation.agent_overlay(s, {"presence_belief": 0.5}, P) is None  # an agent without particles


def test_an_agent_episode_becomes_frames_and_a_gif(states, tmp_path):
    n = 6
    short = render.index_states(states, slice(0, n))
    infos = {k: v[:n] for k, v in _agent_infos(states).items()}
    frames = animation.episode_frames(short, infos, P)
    assert len(frames) == n
    s2 = _state(states, 2)
    want = animation.render_frame(s2, P, animation.agent_overlay(s2, {k: v[2] for k, v in infos.items()}, P))
    np.testing.assert_array_equal(frames[2], want)
    plain = animation.episode_frames(short, {}, P)  # no particles: the world's frames
    np.testing.assert_array_equal(plain[2], render.render_frame(s2, P))
    (gif,) = animation.write_animations([tmp_path / "a.gif"], short, infos, P)
    assert iio.imread(gif).shape[:3] == (n, *frames[0].shape[:2])
