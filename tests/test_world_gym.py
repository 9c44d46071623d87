"""The Gymnasium face: registration, spaces, reproducible resets, render modes, check_env for every mode,
and clear errors for bad actions and bad settings."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import aifdrive
from aifdrive.world.gym_env import denormalize_action
from aifdrive.world.params import MODE_NAMES, make_params


def _make(mode="random", **kw):
    return gym.make(aifdrive.ENV_ID, mode=mode, **kw)


@pytest.mark.parametrize("mode", MODE_NAMES)
def test_check_env_passes_for_every_mode(mode):
    env = _make(mode, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning is a failure here
        check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_spaces_are_flat_boxes_with_normalised_actions():
    env = _make()
    assert isinstance(env.action_space, gym.spaces.Box) and env.action_space.shape == (2,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert isinstance(env.observation_space, gym.spaces.Box) and env.observation_space.shape == (10,)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert env.observation_space.contains(obs)
        if term or trunc:
            break


def test_action_normalisation_maps_to_the_ego_limits():
    p = make_params()
    a = np.asarray(denormalize_action(np.array([[-1, -1], [0, 0], [1, 1], [-0.5, 0.5]], np.float32), p))
    np.testing.assert_allclose(a, [[-6, -3], [0, 0], [3, 3], [-3, 1.5]])


def test_reset_with_a_seed_is_reproducible():
    env = _make("random")
    runs = []
    for seed in (5, 5, 6):
        obs, info = env.reset(seed=seed)
        traj = [obs]
        for _ in range(30):
            obs, *_ = env.step(np.array([0.0, 0.0], np.float32))
            traj.append(obs)
        runs.append((np.stack(traj), info))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    assert runs[0][1]["ped_x_m"] != runs[2][1]["ped_x_m"]


def test_episode_ends_with_terminated_or_truncated():
    env = _make("none", max_steps=20)
    env.reset(seed=0)
    for i in range(20):
        _, r, term, trunc, info = env.step(np.zeros(2, np.float32))
        assert r == pytest.approx(1.0)  # progress [m] at 10 m/s
    assert trunc and not term
    env = _make("none")
    env.reset(seed=0)
    for i in range(65):
        _, _, term, trunc, info = env.step(np.zeros(2, np.float32))
    assert term and info["reached_goal"] and not trunc


def test_rgb_array_and_human_render():
    env = _make("sudden_stop", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    import matplotlib

    matplotlib.use("Agg")  # headless: "human" draws into a window that nobody sees
    human = _make("sudden_stop", render_mode="human")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "FigureCanvasAgg is non-interactive"
        human.reset(seed=0)
        human.step(np.zeros(2, np.float32))
        assert human.render() is None
    human.close()


@pytest.mark.parametrize("action,match", [(np.zeros(3), r"shape \(2,\)"), (np.zeros((1, 2)), r"shape \(2,\)"),
                                          (np.array([np.nan, 0.0]), "finite"), (np.array([0.0, np.inf]), "finite")])  # fmt: skip
def test_bad_actions_are_refused(action, match):
    env = _make()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


def test_bad_settings_are_refused_before_anything_runs():
    with pytest.raises(ValueError, match="mode must be one of"):
        _make("jaywalker")
    with pytest.raises(ValueError, match="dt_s"):
        _make("hesitant", dt_s=-0.1)
    with pytest.raises(ValueError, match="occ_width_m"):
        _make("hesitant", occ_width_m=0.0)
    with pytest.raises(ValueError, match="render_mode"), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gymnasium's own warning comes first
        _make("hesitant", render_mode="ascii")
    with pytest.raises(RuntimeError, match="reset"):
        _make().unwrapped.step(np.zeros(2))
