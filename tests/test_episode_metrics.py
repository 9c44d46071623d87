"""The per-episode lane-use and centre-distance metrics (``rollout.metrics``, episodes.csv columns
min_centre_distance_m, max_y_m, oncoming_lane_s) on trajectories made by hand, their summaries, and the
refusal to resume from batch files written without them."""

import math

import jax
import jax.numpy as jnp
import pytest

from aifdrive.evaluation import metrics, rollout, store
from aifdrive.world import scenario
from aifdrive.world.params import make_params

# ego centre per state; the last state is after the episode's end (alive False) and must not count
EGO_XY = [(0.0, 0.0), (1.0, 1.0), (2.0, 1.8), (3.0, 2.5), (4.0, 1.76), (2.0, 4.0)]
PED_XY = (2.0, -0.2)
ALIVE = [True, True, True, True, True, False]


def hand_episode(env, ego_xy=EGO_XY, ped_xy=PED_XY, alive=ALIVE, ped_exists=True) -> rollout.Episode:
    """An episode whose ego moves through ``ego_xy`` (S+1, 2) past a pedestrian standing at ``ped_xy``."""
    _, s0 = scenario.reset(jax.random.PRNGKey(0), env)
    n = len(ego_xy)
    ped = s0.ped._replace(exists=jnp.array(ped_exists), x_m=jnp.float32(ped_xy[0]), y_m=jnp.float32(ped_xy[1]))
    s = jax.tree.map(lambda a: jnp.stack([a] * n), s0._replace(ped=ped))
    s = s._replace(ego_xy_m=jnp.asarray(ego_xy, jnp.float32))
    return rollout.Episode(state=s, obs=None, action_mps2=None, alive=jnp.asarray(alive), info={})


def test_lane_use_and_centre_distance_of_a_hand_made_episode():
    env = make_params("hesitant")
    assert float(scenario.lane_line_y_m(env)) == pytest.approx(env.lane_width_m / 2)  # ego lane centred on y = 0
    m = rollout.metrics(hand_episode(env), env)
    assert float(m["max_y_m"]) == pytest.approx(2.5)  # the state after the end (y = 4) is not the episode's
    # beyond y = 1.75: the states after steps 2, 3, 4 (y = 1.8, 2.5, 1.76), not 1.0 and not the dead one
    assert float(m["oncoming_lane_s"]) == pytest.approx(3 * env.dt_s)
    # centre to centre: closest at (1, 1), sqrt(1 + 1.2^2); the dead state right at the pedestrian is ignored
    assert float(m["min_centre_distance_m"]) == pytest.approx(math.sqrt(1 + 1.2**2), rel=1e-6)


def test_the_lane_line_follows_the_road_parameters():
    env = make_params("hesitant", lane_width_m=4.0)  # line at -1.75 + 4 = 2.25: only y = 2.5 is beyond
    m = rollout.metrics(hand_episode(env), env)
    assert float(m["oncoming_lane_s"]) == pytest.approx(env.dt_s)
    env = make_params("hesitant", road_right_edge_y_m=-2.0, lane_width_m=3.79)  # line at 1.79: 1.8 and 2.5
    assert float(rollout.metrics(hand_episode(env), env)["oncoming_lane_s"]) == pytest.approx(2 * env.dt_s)


def test_the_initial_state_ends_no_step_and_no_pedestrian_has_no_distance():
    env = make_params("none")
    ego = [(0.0, 2.0), (1.0, 2.0), (2.0, 0.0)]  # starts beyond the line: one step ends there, not two
    m = rollout.metrics(hand_episode(env, ego, alive=[True] * 3, ped_exists=False), env)
    assert float(m["oncoming_lane_s"]) == pytest.approx(env.dt_s) and float(m["max_y_m"]) == pytest.approx(2.0)
    assert float(m["min_centre_distance_m"]) == math.inf and float(m["min_distance_m"]) == math.inf


def row(collided=False, centre=4.0, max_y=1.0, lane_s=0.5, mode="hesitant"):
    return {"mode": mode, "collided": int(collided), "passed": int(not collided), "pass_time_s": 8.0,
            "min_distance_m": centre - 1.0, "min_ttc_s": 1.0, "min_centre_distance_m": centre,
            "max_y_m": max_y, "oncoming_lane_s": lane_s}  # fmt: skip


def test_summaries_of_the_new_columns_and_their_populations():
    rows = [row(collided=True, centre=0.5, max_y=0.0, lane_s=0.0), row(centre=3.0, max_y=2.0, lane_s=1.0),
            row(centre=5.0, max_y=3.0, lane_s=2.0), row(centre=math.inf, max_y=1.0, lane_s=0.0, mode="none")]  # fmt: skip
    s = metrics.summarize(rows)
    # centre distance: MD's population (no collision, a pedestrian); lane use: every run
    assert s["min_centre_distance_m"] == {"mean": 4.0, "se": pytest.approx(1.0), "n": 2}
    assert s["max_y_m"]["mean"] == pytest.approx(1.5) and s["max_y_m"]["n"] == 4
    assert s["oncoming_lane_s"]["mean"] == pytest.approx(0.75) and s["oncoming_lane_s"]["n"] == 4
    old = [{k: v for k, v in r.items() if k not in store.LANE_AND_CENTRE_COLUMNS} for r in rows]
    s_old = metrics.summarize(old)  # rows of an episodes.csv from before the columns: the rest unchanged
    assert all(s_old[k] is None for k in store.LANE_AND_CENTRE_COLUMNS)
    assert s_old["min_distance_m"] == s["min_distance_m"] and s_old["collision_rate"] == s["collision_rate"]


def test_batch_files_without_the_new_columns_are_refused(tmp_path):
    full = {c: 0 for c in store.COLUMNS} | {"agent": "a", "mode": "hesitant", "ped_mode": "hesitant"}
    store.write_batch(tmp_path, [full])
    assert len(store.read_batches(tmp_path)) == 1
    old_cols = [c for c in store.COLUMNS if c not in store.LANE_AND_CENTRE_COLUMNS]
    text = ",".join(old_cols) + "\n" + ",".join(str(full[c]) for c in old_cols) + "\n"
    store.batch_path(tmp_path, "hesitant", [1]).write_text(text)
    with pytest.raises(store.RunMismatch, match="no column min_centre_distance_m, max_y_m, oncoming_lane_s"):
        store.read_batches(tmp_path)
    assert store.batch_path(tmp_path, "hesitant", [1]).read_text() == text
