"""The pedestrian: sampled parameters follow appendix B, it starts hidden, and each mode does what
defines it. Behaviour is checked on the pedestrian alone, driven by a scripted ego that approaches at a
random constant speed, so no collision or goal cuts an episode short."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aifdrive.world import pedestrian, scenario
from aifdrive.world.params import MODE_NAMES, MODES, make_params, mode_id

N_SAMPLE = 4000  # sampled starts / parameters per mode
N_ROLL, T_ROLL = 600, 260  # scripted episodes per mode, steps (26 s: every mode has time to finish)
TOL = 1e-3


@jax.jit
def _reset(keys, params):
    """Initial world states (B, ...) of a batch of resets (the pedestrian drawn by ``pedestrian.sample``)."""
    return jax.vmap(scenario.reset, in_axes=(0, None))(keys, params)[1]


@jax.jit
def _scripted(keys, ego_speed_mps, params):
    """Pedestrian trajectories (B, T + 1) under an ego centre moving from ego_x0 at ego_speed (B,)."""

    def one(key, u):
        k0, k = jax.random.split(key)
        ped0 = pedestrian.sample(k0, params)

        def body(ped, inp):
            k, t = inp
            return (nxt := pedestrian.step(k, ped, params.ego_x0_m + u * t * params.dt_s, params)), nxt

        _, traj = jax.lax.scan(body, ped0, (jax.random.split(k, T_ROLL), jnp.arange(T_ROLL)))
        ego_x = params.ego_x0_m + u * jnp.arange(T_ROLL + 1) * params.dt_s
        return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), ped0, traj), ego_x

    return jax.vmap(one)(keys, ego_speed_mps)


@pytest.fixture(scope="module")
def resets():
    keys = jax.random.split(jax.random.PRNGKey(0), N_SAMPLE)
    return {m: jax.tree.map(np.asarray, _reset(keys, make_params(m))) for m in MODES + ("random", "none")}


@pytest.fixture(scope="module")
def samples(resets):
    return {m: s.ped for m, s in resets.items()}


@pytest.fixture(scope="module")
def rollouts():
    keys = jax.random.split(jax.random.PRNGKey(1), N_ROLL)
    speeds = jax.random.uniform(jax.random.PRNGKey(2), (N_ROLL,), minval=2.0, maxval=12.0)
    out = {}
    for m in MODES:
        traj, ego_x = _scripted(keys, speeds, make_params(m))
        out[m] = (jax.tree.map(np.asarray, traj), np.asarray(ego_x))
    return out


D_ACT = {"hesitant": (15, 25), "deceptive_accelerating": (15, 25), "turning_back": (15, 25),
         "sudden_stop": (15, 20), "sudden_appearance": (10, 15)}  # fmt: skip


@pytest.mark.parametrize("mode", MODES)
def test_sampled_parameters_follow_appendix_b(samples, mode):
    s, p = samples[mode], make_params(mode)
    within = lambda v, lo, hi: bool(np.all((v >= lo - 1e-5) & (v <= hi + 1e-5)))
    assert s.exists.all() and (s.mode == MODES.index(mode)).all()
    assert within(s.v_max_mps, 4, 8) and within(s.a_max_mps2, 4, 8)
    assert within(s.d_act_m, *D_ACT[mode])
    # uniform: the sample spreads over the whole range
    lo, hi = D_ACT[mode]
    assert s.d_act_m.min() < lo + 0.02 * (hi - lo) and s.d_act_m.max() > hi - 0.02 * (hi - lo)
    if mode == "hesitant":
        assert within(s.t_hesitate_s, 0, 1) and within(s.t_move_s, 1.5, 2.5)
    if mode == "deceptive_accelerating":
        assert within(s.v_slow_mps, 1.5, 4) and within(s.d_trig_m, 4, 8)
        assert np.allclose(s.v_target_mps, s.v_slow_mps)
    if mode == "turning_back":
        assert within(s.d_trig_m, 4, 8) and within(s.y_turn_m - p.road_right_edge_y_m, 2, 6)
    if mode == "sudden_stop":
        assert within(s.y_stop_m - p.road_right_edge_y_m, 0, 4)
    if mode in ("hesitant", "turning_back", "sudden_stop"):
        assert within(s.v_target_mps, 1.5, 3)  # walking target speed (ours), below v_max
    if mode == "sudden_appearance":
        assert np.allclose(s.v_target_mps, s.v_max_mps)


def test_start_position_is_the_truncated_gaussian(samples):
    s = samples["random"]
    # clipping to the truck's shadow cuts < 1 % of the mass, so the moments barely move
    se = (2 / 3) / np.sqrt(N_SAMPLE)
    assert abs(s.x_m.mean() - 12.0) < 5 * se + 0.01 and abs(s.y_m.mean() + 4.0) < 5 * se + 0.01
    assert abs(s.x_m.std() - 2 / 3) < 0.05 and abs(s.y_m.std() - 2 / 3) < 0.05
    assert s.x_m.min() > 10.0 and s.y_m.min() > -6.0 and s.y_m.max() < -2.0  # behind the truck, never in it


def test_random_mode_draws_each_mode_equally_and_none_has_no_pedestrian(samples):
    counts = np.bincount(samples["random"].mode, minlength=5)
    expect, sd = N_SAMPLE / 5, np.sqrt(N_SAMPLE * 0.2 * 0.8)
    assert np.all(np.abs(counts - expect) < 5 * sd), counts
    assert samples["random"].exists.all() and not samples["none"].exists.any()


@pytest.mark.parametrize("mode", MODES + ("random",))
def test_pedestrian_starts_hidden_from_the_ego_start(resets, mode):
    p, states = make_params(mode), resets[mode]
    assert not states.ped_visible.any()
    # brute force, on a subset: the sight line from the eye (ego centre) to the start passes through the truck
    eye = np.array([p.ego_x0_m, p.ego_y0_m])
    pts = np.stack([states.ped.x_m, states.ped.y_m], 1)[:1000]
    s = np.linspace(0, 1, 2001)[None, :, None]
    line = eye + s * (pts[:, None] - eye)
    in_truck = np.all((line >= [0, -6]) & (line <= [10, -2]), axis=-1).any(1)
    assert in_truck.all()


def _activation_index(traj, ego_x):
    """Step at which each episode first has the ego within d_act (longitudinal, from the ego centre)."""
    gap = traj.x_m - ego_x
    hit = gap <= traj.d_act_m
    return np.where(hit.any(1), np.argmax(hit, 1), -1)


@pytest.mark.parametrize("mode", MODES)
def test_every_mode_waits_for_activation_and_stays_within_its_limits(rollouts, mode):
    traj, ego_x = rollouts[mode]
    act = _activation_index(traj, ego_x)
    assert (act >= 0).all()  # every scripted ego comes close enough
    steps = np.arange(T_ROLL + 1)[None]
    before = steps <= act[:, None]  # state t is the one before step t is taken
    assert np.all(np.where(before, traj.y_m == traj.y0_m, True))
    assert np.all(np.where(before, traj.vy_mps == 0, True))
    assert np.all(traj.active[np.arange(N_ROLL), act + 1]) and not np.any(np.where(before, traj.active, False))
    assert np.all(np.abs(traj.vy_mps) <= traj.v_max_mps + TOL)
    accel = np.diff(traj.vy_mps, axis=1) / 0.1  # (B, T): acceleration of step t -> t+1
    if mode == "sudden_appearance":  # its activation step jumps to sa_initial_speed_frac * v_max by design
        accel[np.arange(N_ROLL), act] = 0.0
    assert np.all(np.abs(accel) <= traj.a_max_mps2[:, 1:] + TOL)
    if mode in ("hesitant", "turning_back", "sudden_stop"):
        assert np.all(np.abs(traj.vy_mps) <= traj.v_target_mps + TOL)


def test_sudden_stop_halts_at_its_stop_line(rollouts):
    traj, _ = rollouts["sudden_stop"]
    assert np.all(traj.y_m <= traj.y_stop_m + TOL)
    assert np.all(traj.vy_mps >= -TOL)  # never retreats
    np.testing.assert_allclose(traj.y_m[:, -1], traj.y_stop_m[:, -1], atol=TOL)
    assert np.all(np.abs(traj.vy_mps[:, -1]) < TOL)


def test_turning_back_turns_at_most_at_its_turning_point_and_returns(rollouts):
    traj, ego_x = rollouts["turning_back"]
    assert np.all(traj.y_m <= traj.y_turn_m + TOL)
    assert np.all(traj.y_m >= traj.y0_m - TOL)
    # it went out into the road and came back to where it started, at rest
    assert np.all(traj.y_m.max(1) > traj.y0_m[:, 0] + 0.5)
    np.testing.assert_allclose(traj.y_m[:, -1], traj.y0_m[:, -1], atol=TOL)
    assert np.all(np.abs(traj.vy_mps[:, -1]) < TOL)
    # the retreat starts when the ego is within d_trig or at the turning point, not before
    trig = np.argmax(traj.triggered, 1)
    gap = traj.x_m - ego_x
    n = np.arange(N_ROLL)
    at_turn = traj.y_m[n, trig - 1] >= traj.y_turn_m[n, 0] - 1e-3
    assert np.all((gap[n, trig - 1] < traj.d_trig_m[:, 0]) | at_turn)


def test_deceptive_accelerates_only_after_its_trigger(rollouts):
    traj, ego_x = rollouts["deceptive_accelerating"]
    gap = traj.x_m - ego_x
    n = np.arange(N_ROLL)
    trig = np.argmax(gap < traj.d_trig_m, 1)  # first state whose step sees the ego within d_trig
    assert (gap < traj.d_trig_m).any(1).all()
    steps = np.arange(T_ROLL + 1)[None]
    # up to and including the trigger step's start, it never exceeds v_slow
    assert np.all(np.where(steps <= trig[:, None], traj.vy_mps <= traj.v_slow_mps + TOL, True))
    assert np.all(traj.triggered[n, trig + 1]) and not np.any(np.where(steps <= trig[:, None], traj.triggered, False))
    # then it runs at v_max
    np.testing.assert_allclose(traj.vy_mps[:, -1], traj.v_max_mps[:, -1], atol=TOL)
    assert np.all(traj.v_max_mps[:, 0] > traj.v_slow_mps[:, 0] - TOL)


def test_hesitant_alternates_moving_and_hesitating(rollouts):
    traj, _ = rollouts["hesitant"]
    switches = np.abs(np.diff(traj.hesitating.astype(int), axis=1)).sum(1)
    assert np.all(switches >= 2)  # moved, hesitated, moved again
    n = np.arange(N_ROLL)
    # a hesitation long enough to brake from the walking speed ends with a halt or a slight reverse
    long = traj.t_hesitate_s[:, 0] >= traj.v_target_mps[:, 0] / traj.a_max_mps2[:, 0] + 0.3
    first = np.argmax(traj.hesitating, 1)
    seg = np.arange(T_ROLL + 1)[None]
    in_first = (seg >= first[:, None]) & (seg < first[:, None] + np.round(traj.t_hesitate_s[:, :1] / 0.1))
    min_v = np.where(in_first, traj.vy_mps, np.inf).min(1)
    assert long.sum() > 50 and np.all(min_v[long] <= TOL)
    assert np.all(traj.vy_mps >= -make_params("hesitant").hes_reverse_speed_mps - TOL)
    reversed_ = (traj.vy_mps < -TOL).any(1)
    assert 0.2 < reversed_[long].mean() < 1.0  # some hesitations are slight reverses (p = 0.5 each)


def test_sudden_appearance_bursts_out_then_runs_at_v_max(rollouts):
    traj, ego_x = rollouts["sudden_appearance"]
    act = _activation_index(traj, ego_x)
    n = np.arange(N_ROLL)
    frac = make_params("sudden_appearance").sa_initial_speed_frac
    assert np.all(traj.vy_mps[n, act + 1] >= frac * traj.v_max_mps[:, 0] - TOL)
    np.testing.assert_allclose(traj.vy_mps[:, -1], traj.v_max_mps[:, -1], atol=TOL)


def test_mode_ids_are_the_paper_order(samples):
    # MODE_NAMES lists the behaviour modes in appendix B's order; a mode's id is its index there
    assert MODE_NAMES == ("hesitant", "deceptive_accelerating", "turning_back", "sudden_stop", "sudden_appearance",
                          "random", "none")  # fmt: skip
    ids = {"hesitant": pedestrian.HESITANT, "deceptive_accelerating": pedestrian.DECEPTIVE,
           "turning_back": pedestrian.TURNING_BACK, "sudden_stop": pedestrian.SUDDEN_STOP,
           "sudden_appearance": pedestrian.SUDDEN_APPEARANCE, "random": pedestrian.RANDOM, "none": pedestrian.NONE}  # fmt: skip
    for name, i in ids.items():
        assert MODE_NAMES[i] == name and mode_id(name) == i and make_params(name).mode == i, name
    # the constants the pedestrian branches on are the ids it carries: its own mode's (random: one of the five)
    for name in MODES:
        assert np.all(samples[name].mode == ids[name]), name
    assert set(np.unique(samples["random"].mode).tolist()) == {ids[m] for m in MODES}
