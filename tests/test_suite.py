"""The scenario suite (``world.suite``): its families, its splits, and a suite run in which every episode
meets the world it drew."""

from __future__ import annotations

import csv

import jax
import numpy as np
import pytest

from aifdrive.agents import registry
from aifdrive.evaluation import rollout
from aifdrive.evaluation import run as run_lib
from aifdrive.evaluation.spec import AgentSpec, EvalConfig
from aifdrive.world import suite
from aifdrive.world.params import MODES, make_params


def _worlds(split, n=300, mode="hesitant"):
    return [suite.episode_world("varied", split, suite.split_seed(s, split), mode) for s in range(n)]


def test_the_paper_family_is_the_papers_world_exactly():
    for mode in (*MODES, "none"):
        assert suite.episode_world("paper", "test", 12345, mode) == make_params(mode)


def test_train_and_test_never_share_an_episode_seed_nor_one_of_a_plain_run():
    seeds = np.arange(1000) * 7919
    train = {suite.split_seed(s, "train") for s in seeds}
    test = {suite.split_seed(s, "test") for s in seeds}
    assert not train & test and all(s % 2 == 0 for s in train) and all(s % 2 == 1 for s in test)
    plain = EvalConfig(AgentSpec.of("rule_based"))
    runs = {split: EvalConfig(AgentSpec.of("rule_based"), suite="paper", split=split) for split in suite.SPLITS}
    for mode in MODES:
        ours = {plain.episode_seed(mode, i) for i in range(500)}
        tr, te = ({c.episode_seed(mode, i) for i in range(500)} for c in runs.values())
        assert not (ours & tr) and not (ours & te) and not (tr & te)


def test_train_never_draws_the_held_out_part_of_a_range_and_test_does():
    train, test = _worlds("train"), _worlds("test")
    for name in suite.HELD_OUT:
        r = suite.VARIED[name]
        field = {"walk_scale": "ped_walk_speed_hi_mps"}.get(name, name)
        edge = r.held_out_from * (3.0 if name == "walk_scale" else 1.0)  # the paper's walking speed hi is 3 m/s
        assert max(getattr(w, field) for w in train) < edge
        assert max(getattr(w, field) for w in test) > edge
    assert len(suite.HELD_OUT) >= 2


def test_a_drawn_world_keeps_the_pedestrian_behind_its_truck_and_is_the_same_every_time():
    for w in _worlds("test", 100):
        far_end = w.occ_cx_m + 0.5 * w.occ_length_m
        assert far_end + 0.5 <= w.ped_start_x_mean_m <= far_end + 3.5
        assert w.ped_start_y_mean_m == w.occ_cy_m
        assert w.occ_cy_m + 0.5 * w.occ_width_m == pytest.approx(-2.0)  # 0.25 m from the kerb, as the paper's
    assert suite.episode_world("varied", "test", 7, "none") == suite.episode_world("varied", "test", 7, "none")
    assert suite.episode_world("varied", "test", 7, "none") != suite.episode_world("varied", "test", 9, "none")


def test_a_suite_run_gives_the_empty_road_its_share_and_each_episode_its_own_world(tmp_path):
    cfg = EvalConfig(AgentSpec.of("rule_based"), ("hesitant", "none"), 2, 0, suite="varied", split="test")
    res = run_lib.evaluate(cfg, tmp_path, batch_size=4, workers=1, progress=False)
    assert [r["mode"] for r in res.rows].count("none") == 5  # 2.5 x 2 episodes
    worlds = list(csv.DictReader(open(tmp_path / "worlds.csv")))
    assert len(worlds) == 7 and len({w["occ_length_m"] for w in worlds}) == 7
    # the batch ran each episode in its drawn world: the same episode alone in that world gives the same outcome
    row = next(r for r in res.rows if r["mode"] == "hesitant")
    env = suite.episode_world("varied", "test", row["seed"], "hesitant")
    agent = registry.make("rule_based", make_params("random"))
    alone = rollout.outcome(jax.random.PRNGKey(row["seed"]), agent, env, max_steps=int(env.max_steps))
    assert int(alone["n_steps"]) == row["n_steps"] and bool(alone["collided"]) == row["collided"]
    assert float(alone["min_distance_m"]) == pytest.approx(row["min_distance_m"], abs=1e-4)
    assert res.summary["suite"] == "varied" and res.summary["split"] == "test"
    assert sum(b["n"] for b in res.summary["by_field"]["occ_length_m"]) == 2  # the behaviour modes' episodes
