"""Sensor faults (world.sensor): off by default they leave the observation as the world reported it before
faults existed; each one changes only the observation (the true state is the same for the same key and
actions); missed detections at 1 never report one; latency k reports the k-steps-old detection; phantoms
lie in the truck's shadow at their stated rate; bad values are refused naming the parameter."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.evaluation.spec import world_items
from aifdrive.world import geometry, make_params, pedestrian, scenario, sensor
from aifdrive.world.params import MAX_OBS_LATENCY_STEPS

N_EP, N_STEPS = 64, 100


def _actions(key):
    """Mild random longitudinal actions, so the episodes differ in speed and last a while."""
    return jnp.stack([jax.random.uniform(key, (N_STEPS,), minval=-1.5, maxval=0.5), jnp.zeros(N_STEPS)], axis=-1)


@jax.jit
def _rollouts(keys, params):
    """(states (B, T+1, ...), obs (B, T+1, 10), observation keys (B, T+1, 2)) of open-loop episodes."""

    def one(key):
        k_act, key = jax.random.split(key)
        key, k_reset = jax.random.split(key)
        obs0, s0 = scenario.reset(k_reset, params)
        k_obs0 = jax.random.split(k_reset)[1]

        def body(carry, action):
            key, s = carry
            key, k = jax.random.split(key)
            obs, s, *_ = scenario.step(k, s, action, params)
            return (key, s), (s, obs, jax.random.split(k)[1])

        _, (ss, obs, k_obs) = jax.lax.scan(body, (key, s0), _actions(k_act))
        cat = lambda a, b: jnp.concatenate([a[None], b])
        return jax.tree.map(cat, s0, ss), cat(obs0, obs), cat(k_obs0, k_obs)

    return jax.vmap(one)(keys)


@pytest.fixture(scope="module")
def keys():
    return jax.vmap(jax.random.PRNGKey)(jnp.arange(N_EP))


@pytest.fixture(scope="module")
def clean(keys):
    return jax.tree.map(np.asarray, _rollouts(keys, make_params("random")))


def _alive(states):
    """(B, T+1) bool: the step belongs to the episode (up to its first terminal state)."""
    done = np.asarray(states.collided) | np.asarray(states.reached_goal)
    return np.concatenate([np.ones_like(done[:, :1]), ~done[:, :-1]], axis=1)


def test_default_observation_is_the_fault_free_formula(keys, clean):
    """The observation as the world built it before faults: ego, o_p, the true position plus
    N(0, std^2) drawn from the observation key itself, o_c (checked at std 0 and 0.3)."""
    states = clean[0]
    assert np.asarray(states.ped_visible).any()  # the check sees detections
    for std in (0.0, 0.3):
        p = make_params("random", meas_noise_std_m=std)
        s, o, k = jax.tree.map(np.asarray, _rollouts(keys, p))
        noise = np.asarray(jax.vmap(jax.vmap(lambda kk: jax.random.normal(kk, (2,))))(jnp.asarray(k))) * std
        seen = s.ped_visible
        xy = np.stack([s.ped.x_m, s.ped.y_m], -1)
        want = np.concatenate([s.ego_xy_m, s.ego_v_mps, s.ego_a_mps2, seen[..., None].astype(np.float32),
                               np.where(seen[..., None], xy + noise, 0.0), s.collided[..., None]], -1)  # fmt: skip
        # exact at std 0; with noise, XLA may fuse the multiply-add (one rounding, 1 ulp)
        np.testing.assert_allclose(o, want.astype(np.float32), rtol=0, atol=0 if std == 0 else 2e-6)


FAULTS = {"meas_noise_std_m": 0.5, "detect_miss_prob": 0.5, "obs_latency_steps": 3, "phantom_rate_per_step": 0.1}


@pytest.mark.parametrize("name", FAULTS)
def test_a_fault_changes_only_the_observation(keys, clean, name):
    states, obs, _ = clean
    f_states, f_obs, _ = jax.tree.map(np.asarray, _rollouts(keys, make_params("random", **{name: FAULTS[name]})))
    for a, b in zip(jax.tree.leaves(states), jax.tree.leaves(f_states)):
        np.testing.assert_array_equal(a, b)  # the true world, its detection history included
    np.testing.assert_array_equal(obs[..., :6], f_obs[..., :6])  # the ego's own state is never faulty
    np.testing.assert_array_equal(obs[..., 9], f_obs[..., 9])
    assert not np.array_equal(obs[..., 6:9], f_obs[..., 6:9])
    if name == "phantom_rate_per_step":  # a phantom never replaces a real detection
        seen = obs[..., 6] > 0.5
        np.testing.assert_array_equal(obs[seen], f_obs[seen])


def test_missed_detection_at_one_never_reports_a_detection(keys, clean):
    assert clean[1][..., 6].sum() > 100
    _, obs, _ = jax.tree.map(np.asarray, _rollouts(keys, make_params("random", detect_miss_prob=1.0, meas_noise_std_m=0.3)))
    assert not obs[..., 6:9].any()


def test_missed_detections_drop_about_their_share(keys, clean):
    p = 0.3
    _, obs, _ = jax.tree.map(np.asarray, _rollouts(keys, make_params("random", detect_miss_prob=p)))
    seen = clean[1][..., 6] > 0.5
    assert not (obs[~seen, 6] > 0.5).any()  # a miss never adds a detection
    kept = (obs[seen, 6] > 0.5).mean()
    n = seen.sum()
    assert abs(kept - (1 - p)) < 5 * np.sqrt(p * (1 - p) / n), (kept, n)


@pytest.mark.parametrize("k", [1, 3])
def test_latency_reports_the_k_steps_old_detection(keys, clean, k):
    states, obs, _ = clean
    _, lag, _ = jax.tree.map(np.asarray, _rollouts(keys, make_params("random", obs_latency_steps=k)))
    alive = _alive(states)
    np.testing.assert_array_equal(lag[..., :6], obs[..., :6])  # the ego's own state is current
    old = np.concatenate([np.repeat(obs[:, :1, 6:9], k, axis=1), obs[:, :-k, 6:9]], axis=1)  # before t = k: the start
    np.testing.assert_array_equal(lag[..., 6:9][alive], old[alive])
    assert not np.array_equal(lag[..., 6:9][alive], obs[..., 6:9][alive])


def test_phantoms_lie_in_the_shadow_at_their_rate(keys):
    """No pedestrian, rate r: the share of steps with a (false) detection is r within 5 standard errors
    (minus the chance that no candidate of a step is hidden, below 1e-3 on this road), and every phantom
    is hidden from the driver's eye at that step, in the phantom band, and not inside the truck."""
    rate = 0.05
    p = make_params("none", phantom_rate_per_step=rate)
    states, obs, _ = jax.tree.map(np.asarray, _rollouts(keys, p))
    n = obs[..., 6].size
    share = (obs[..., 6] > 0.5).mean()
    assert abs(share - rate) < 5 * np.sqrt(rate * (1 - rate) / n), (share, n)
    ghost = obs[..., 6] > 0.5
    xy, ego = obs[ghost][:, 7:9], states.ego_xy_m[ghost]
    c, size = scenario.occluder(p)
    assert not np.asarray(geometry.is_visible(pedestrian.eye_xy(jnp.asarray(ego), p), jnp.asarray(xy), c, size)).any()
    lo, hi = (np.asarray(b) for b in sensor.phantom_region(p))
    t_lo, t_hi = (np.asarray(b) for b in geometry.box_bounds(c, size))
    assert ((xy >= lo) & (xy <= hi)).all()
    assert not ((xy >= t_lo) & (xy <= t_hi)).all(axis=-1).any()
    # off by default: the same keys give no detection at all on the empty road
    assert not np.asarray(_rollouts(keys, make_params("none"))[1])[..., 6].any()


@pytest.mark.parametrize("name,value,allowed", [
    ("detect_miss_prob", 1.5, "[0.0, 1.0]"), ("phantom_rate_per_step", -0.1, "[0.0, 1.0]"),
    ("obs_latency_steps", MAX_OBS_LATENCY_STEPS + 1, f"[0, {MAX_OBS_LATENCY_STEPS}]"),
    ("obs_latency_steps", 1.5, "integer"), ("phantom_reach_m", -1.0, "[0.0, 100.0]"),
])  # fmt: skip
def test_bad_fault_values_name_the_parameter(name, value, allowed):
    with pytest.raises(ValueError, match=rf"{name} must be .*{allowed.replace('[', '.').replace(']', '.')}"):
        make_params(**{name: value})
    with pytest.raises(ValueError, match=name):
        world_items({name: value})


def test_a_bool_world_parameter_takes_true_or_false_only():
    assert world_items({"ego_point_mass": True}) == (("ego_point_mass", True),)
    for bad in (1, 1.0, "yes"):
        with pytest.raises(ValueError, match="ego_point_mass must be true or false"):
            world_items({"ego_point_mass": bad})
