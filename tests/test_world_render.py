"""The top-down picture: shape and dtype, the shadow agrees with f_v, a caller's artists are drawn in the
blit, animations are written."""

import imageio.v3 as iio
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from aifdrive.world import geometry, make_params, render, scenario


@pytest.fixture(scope="module")
def scene():
    p = make_params("sudden_stop")
    _, s0 = jax.jit(scenario.reset)(jax.random.PRNGKey(0), p)  # jitted as the Gymnasium wrapper does: compiled once
    step = jax.jit(scenario.step)
    s, key = s0, jax.random.PRNGKey(1)
    states = [s0]
    for _ in range(34):
        key, k = jax.random.split(key)
        _, s, *_ = step(k, s, jnp.zeros(2), p)
        states.append(s)
    return p, states


def test_frame_shape_dtype_and_it_changes_as_the_ego_moves(scene):
    p, states = scene
    f0, f1 = render.render_frame(states[0], p), render.render_frame(states[20], p)
    assert f0.shape == (*render.frame_size(p), 3) == (226, 960, 3) and f0.dtype == np.uint8
    assert (f0 != f1).any(axis=-1).mean() > 0.005
    # drawing is reused, not accumulated: the same state gives the same picture
    np.testing.assert_array_equal(render.render_frame(states[0], p), f0)


def test_the_picture_follows_the_geometry(scene):
    p, states = scene
    far = p.replace(goal_x_m=80.0)
    assert render.view_x_m(far)[1] == 85.0
    f = render.render_frame(states[0], far)
    assert f.shape == (*render.frame_size(far), 3) and f.shape[0] < render.frame_size(p)[0]


def test_hidden_pedestrian_is_ghosted_visible_one_is_solid(scene):
    p, states = scene
    hidden = next(s for s in states if not bool(s.ped_visible))
    shown = hidden._replace(ped_visible=jnp.array(True))
    a, b = render.render_frame(hidden, p), render.render_frame(shown, p)
    assert (a != b).any()


def test_a_callers_artists_are_drawn_in_the_blit_and_do_not_stick(scene):
    p, states = scene
    c = render.canvas(p)
    assert render.canvas(p) is c  # one canvas per geometry
    plain = c.draw(states[10], p)
    np.testing.assert_array_equal(plain, render.render_frame(states[10], p))
    (line,) = c.ax.plot([-20.0, 30.0], [-1.0, 4.0], color="magenta", lw=3)
    label = c.fig.text(0.9, 1 - 0.5 * render.HEADER_PX / c.height_px, "header", va="center")  # mid-header
    for a in (line, label):
        a.set_animated(True)  # never part of the background
    try:
        drawn = c.draw(states[10], p, note="a note", under_ego=[line], header=[label])
        assert (drawn != plain).any(axis=-1).mean() > 0.005
        assert (drawn[: render.HEADER_PX] != plain[: render.HEADER_PX]).any()  # the header strip changed too
        np.testing.assert_array_equal(c.draw(states[10], p), plain)  # the next plain frame is plain again
    finally:
        line.remove()
        label.remove()


def test_shadow_polygon_agrees_with_visibility():
    p = make_params()
    c, size = np.array([p.occ_cx_m, p.occ_cy_m]), np.array([p.occ_length_m, p.occ_width_m])
    rng = np.random.default_rng(3)
    for eye in ([-25.0, 0.0], [3.0, 0.5], [14.0, -1.0], [30.0, 4.0]):
        poly = render.shadow_polygon(eye, c, size)
        pts = rng.uniform([-30, -12], [45, 8], (4000, 2))
        in_shadow = MplPath(poly).contains_points(pts) | (np.asarray(geometry.point_box_distance(pts, c, size)) == 0)
        hidden = ~np.asarray(geometry.is_visible(np.asarray(eye), pts, c, size))
        # disagreement only on the shadow's edges (the polygon's boundary is where both tests are ill-posed)
        edges = np.concatenate([poly, poly[:1]])
        d_edge = np.min([_segment_distance(pts, a, b) for a, b in zip(edges[:-1], edges[1:])], axis=0)
        assert np.all((in_shadow == hidden) | (d_edge < 1e-3)), eye
        assert hidden.mean() > 0.02
    assert render.shadow_polygon(c, c, size) is None  # eye inside the truck


def _segment_distance(pts, a, b):
    ab = b - a
    t = np.clip(((pts - a) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(pts - (a + t[:, None] * ab), axis=1)


def test_gym_render_returns_the_same_picture(scene):
    import gymnasium as gym

    import aifdrive

    env = gym.make(aifdrive.ENV_ID, mode="sudden_stop", render_mode="rgb_array")
    env.reset(seed=0)
    np.testing.assert_array_equal(env.render(), render.render_frame(env.unwrapped.state, env.unwrapped.params))


def test_write_gif_and_mp4(scene, tmp_path):
    p, states = scene
    frames = [render.render_frame(s, p) for s in states[:5]]
    gif = render.write_animation(tmp_path / "a.gif", frames, fps=10)
    back = iio.imread(gif)
    assert back.shape[0] == 5 and back.shape[1:3] == frames[0].shape[:2]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.gif"]  # no temporary file left
    if render.has_mp4_support():
        assert render.write_animation(tmp_path / "a.mp4", frames).stat().st_size > 0
    with pytest.raises(ValueError, match=".gif or .mp4"):
        render.write_animation(tmp_path / "a.avi", frames)
    with pytest.raises(ValueError, match="at least one frame"):
        render.write_animation(tmp_path / "b.gif", [])


def test_render_frames_of_a_stacked_episode(scene):
    p, states = scene
    stacked = jax.tree.map(lambda *xs: np.stack(xs), *states[:4])
    frames = render.render_frames(stacked, p)
    assert len(frames) == 4
    np.testing.assert_array_equal(frames[2], render.render_frame(states[2], p))
