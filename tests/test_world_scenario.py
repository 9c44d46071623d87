"""The pure world: jit and eager agree, 1,000 cruise episodes run as one vmapped scan, episodes freeze
once ended, and bad input fails before anything runs with a message naming the parameter."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.evaluation.simulate import cruise_episode, cruise_rollout_batch
from aifdrive.world import make_params, mode_id, scenario
from aifdrive.world.params import MODE_NAMES, MODES

N_EP = 1000


@pytest.fixture(scope="module")
def cruise_batches():
    """Cruise episodes (B, T + 1, ...) for the random mode and for the empty road."""
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(N_EP))  # episode i is seed i
    out = {}
    for m in ("random", "none"):
        p = make_params(m)
        out[m] = jax.tree.map(np.asarray, cruise_rollout_batch(keys, p, int(p.max_steps)))
    return out


def _eager_and_jit_episode(mode, seed, n_steps=15):
    p = make_params(mode)
    rng = np.random.default_rng(seed)
    actions = rng.uniform([-6, -3], [3, 3], (n_steps, 2)).astype(np.float32)
    step_jit = jax.jit(scenario.step)
    out = []
    for step in (scenario.step, step_jit):
        key = jax.random.PRNGKey(seed)
        key, k = jax.random.split(key)
        obs, s = (scenario.reset if step is scenario.step else jax.jit(scenario.reset))(k, p)
        traj = [(obs, s)]
        for a in actions:
            key, k = jax.random.split(key)
            obs, s, r, term, trunc, info = step(k, s, jnp.asarray(a), p)
            traj.append((obs, s, r, term, trunc, info))
        out.append(traj)
    return out


@pytest.mark.parametrize("mode,seed", [("sudden_appearance", 1), ("hesitant", 2)])
def test_jit_and_eager_agree(mode, seed):
    eager, jitted = _eager_and_jit_episode(mode, seed)
    for a, b in zip(eager, jitted):
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-5, atol=1e-5)


def test_vmapped_scan_over_a_thousand_cruise_episodes(cruise_batches):
    s = cruise_batches["random"]
    T = make_params().max_steps
    assert s.ego_xy_m.shape == (N_EP, T + 1, 2) and s.ped.y_m.shape == (N_EP, T + 1)
    # cruise holds 10 m/s straight ahead
    assert np.allclose(s.ego_v_mps, [10.0, 0.0]) and np.allclose(s.ego_xy_m[..., 1], 0.0)
    collided, goal = s.collided[:, -1], s.reached_goal[:, -1]
    assert not np.any(collided & goal)
    assert np.all(collided | goal)  # at 10 m/s the goal is 6.5 s away, well within 15 s
    assert 0.3 < collided.mean() < 1.0  # the world is hard for a driver that ignores the pedestrian
    # once ended, an episode repeats its terminal state (so fixed-length scans are exact)
    end = np.argmax(s.collided | s.reached_goal, axis=1)
    for i in range(0, N_EP, 97):
        tail = jax.tree.map(lambda a: a[i, end[i]:], s)
        for leaf in jax.tree.leaves(tail):
            assert np.all(leaf == leaf[:1])
    assert set(np.unique(s.ped.mode)) == set(range(5))


def test_batched_scan_replays_the_stepped_episode_of_the_same_seed(cruise_batches):
    p = make_params("random")
    for seed in (3, 17):
        stepped = cruise_episode(seed, p)
        n = len(stepped.step)
        batched = jax.tree.map(lambda a: a[seed, :n], cruise_batches["random"])
        for x, y in zip(jax.tree.leaves(stepped), jax.tree.leaves(batched)):
            np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-6, atol=1e-6)


def test_empty_road_reaches_the_goal_at_6_5_s(cruise_batches):
    s = cruise_batches["none"]
    assert not s.collided.any() and not s.ped_visible.any()
    end = np.argmax(s.reached_goal, axis=1)
    assert np.all(end == 65)  # (40 - (-25)) m / 10 m/s / 0.1 s


def test_info_and_observation_of_a_state():
    p = make_params("sudden_stop")
    obs, s = scenario.reset(jax.random.PRNGKey(0), p)
    assert obs.shape == (scenario.OBS_SIZE,) and obs.dtype == jnp.float32
    np.testing.assert_allclose(obs[:6], [-25, 0, 10, 0, 0, 0])
    assert obs[6] == 0 and np.all(obs[7:9] == 0)  # hidden: no measurement
    info = scenario.info(s, p)
    assert float(info["ttc_s"]) == p.ttc_cap_s and bool(info["ped_exists"])
    assert float(info["distance_m"]) == pytest.approx(float(info["ped_x_m"]) - (-25 + 2.25), abs=0.7)


@pytest.mark.parametrize("bad,name", [({"dt_s": -0.1}, "dt_s"), ({"dt_s": 0.0}, "dt_s"),
                                      ({"occ_length_m": 0.0}, "occ_length_m"), ({"occ_width_m": 0.0}, "occ_width_m"),
                                      ({"ped_v_max_lo_mps": 9.0}, "ped_v_max_lo_mps"),
                                      ({"collision_dist_m": float("nan")}, "collision_dist_m")])  # fmt: skip
def test_bad_parameters_name_themselves(bad, name):
    with pytest.raises(ValueError, match=name):
        make_params("hesitant", **bad)


def test_unknown_mode_lists_the_allowed_ones():
    with pytest.raises(ValueError, match="mode must be one of .*sudden_stop"):
        make_params("jaywalker")
    with pytest.raises(ValueError, match="unknown .*dt"):
        make_params("hesitant", dt=0.1)
    assert [mode_id(m) for m in MODE_NAMES] == list(range(len(MODE_NAMES))) and len(MODES) == 5


def test_step_rejects_an_action_of_the_wrong_shape():
    p = make_params()
    _, s = scenario.reset(jax.random.PRNGKey(0), p)
    with pytest.raises(ValueError, match=r"action must have shape \(2,\)"):
        scenario.step(jax.random.PRNGKey(1), s, jnp.zeros(3), p)


@pytest.mark.parametrize("point_mass", [False, True])
def test_only_the_point_mass_ego_moves_sideways_from_rest(point_mass):
    """The paper's ego (longitudinal and lateral acceleration) slides sideways at rest, up to the lateral
    speed limit; ours with the heading limit cannot move sideways without moving forward."""
    env = make_params("none", ego_point_mass=point_mass)
    xy, v = jnp.zeros(2), jnp.zeros(2)
    for _ in range(12):  # 1 s to the 3 m/s lateral speed limit, 2.25 m aside, short of the road edge
        xy, v, _ = scenario.ego_step(xy, v, jnp.array([0.0, env.ego_accel_lat_max_mps2]), env)
    assert float(xy[0]) == 0.0
    if point_mass:
        assert float(v[1]) == pytest.approx(env.ego_lat_speed_max_mps) and float(xy[1]) == pytest.approx(2.25)
    else:
        assert float(xy[1]) == 0.0 and float(v[1]) == 0.0
