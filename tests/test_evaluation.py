"""Evaluation without running episodes: metric definitions on hand-made episodes, seeds, the result
store (identity, refusal, lock), and the tables beside the paper."""

import math
import os
from types import SimpleNamespace

import numpy as np
import pytest

from aifdrive.agents import registry
from aifdrive.evaluation import batch, metrics, report, spec, store, sweeps
from aifdrive.world.params import MODES


def ep(mode="hesitant", collided=False, passed=True, pt=8.0, md=3.0, ttc=1.5, episode=0):
    return {"mode": mode, "episode": episode, "collided": int(collided), "passed": int(passed),
            "timed_out": int(not collided and not passed), "pass_time_s": pt if passed and not collided else math.nan,
            "min_distance_m": md, "min_ttc_s": ttc}  # fmt: skip


# ---- metrics -------------------------------------------------------------------------------------


def test_mean_se_uses_the_sample_standard_deviation():
    s = metrics.mean_se([1.0, 2.0, 3.0])
    assert s["mean"] == 2.0 and s["n"] == 3 and s["se"] == pytest.approx(1 / math.sqrt(3))
    assert metrics.mean_se([4.0]) == {"mean": 4.0, "se": None, "n": 1}
    assert metrics.mean_se([]) is None


def test_populations_of_each_metric():
    rows = [
        ep(collided=True, passed=False, md=0.5, ttc=0.0),  # a collision: only in CR / PR
        ep(passed=True, pt=8.0, md=3.0, ttc=1.0),
        ep(passed=True, pt=10.0, md=5.0, ttc=50.0),  # TTC capped at 10 s
        ep(passed=False, md=4.0, ttc=2.0),  # timed out: a pass for PR, no pass time, in MD / TTC
    ]
    s = metrics.summarize(rows)
    assert (s["n_episodes"], s["n_collided"], s["n_reached_goal"], s["n_timed_out"]) == (4, 1, 2, 1)
    assert s["collision_rate"]["mean"] == 0.25 and s["pass_rate"]["mean"] == 0.75
    assert s["collision_rate"]["se"] == pytest.approx(math.sqrt(0.25 * 0.75 / 3))
    assert s["pass_time_s"]["mean"] == 9.0 and s["pass_time_s"]["n"] == 2
    assert s["min_distance_m"]["mean"] == pytest.approx(4.0) and s["min_distance_m"]["n"] == 3
    assert s["min_ttc_s"]["mean"] == pytest.approx((1.0 + 10.0 + 2.0) / 3)


def test_no_successful_episode_gives_none_like_the_papers_table():
    s = metrics.summarize([ep(collided=True, passed=False) for _ in range(3)])
    assert s["pass_rate"] == {"mean": 0.0, "se": 0.0, "n": 3}
    assert s["pass_time_s"] is None and s["min_distance_m"] is None and s["min_ttc_s"] is None
    md, _ = report.run_table({"hesitant": s, "all": s}, ["hesitant"], None, "t")
    assert "| Hesitant | 3 | 0 | 0.000 ± 0.000 | 1.000 ± 0.000 | - | - | - |" in md


def test_all_timed_out_is_a_full_pass_rate_without_pass_time():
    s = metrics.summarize([ep(passed=False, md=2.0 + i, ttc=1.0) for i in range(4)])
    assert s["pass_rate"]["mean"] == 1.0 and s["n_timed_out"] == 4
    assert s["pass_time_s"] is None and s["min_distance_m"]["mean"] == 3.5


def test_mode_none_has_no_distance_and_is_not_pooled():
    rows = [ep("none", md=math.inf, ttc=10.0, pt=6.5), ep("hesitant", collided=True, passed=False)]
    by = metrics.summarize_by_mode(rows, ["hesitant", "none"], pooled_modes=["hesitant"])
    assert by["none"]["min_distance_m"] is None and by["none"]["min_ttc_s"]["mean"] == 10.0
    assert by["none"]["pass_time_s"]["mean"] == 6.5
    assert by["all"]["n_episodes"] == 1 and by["all"]["collision_rate"]["mean"] == 1.0
    assert metrics.summarize_by_mode(rows[:1], ["none"], pooled_modes=[])["all"] is None


def test_standard_error_matches_the_papers_rounding():
    # the paper's Reactive: CR 0.822 +- 0.016 over 600 runs
    s = metrics.summarize([ep(collided=i < 493, passed=i >= 493) for i in range(600)])
    assert round(s["collision_rate"]["mean"], 3) == 0.822 and round(s["collision_rate"]["se"], 3) == 0.016


# ---- seeds and parsing -------------------------------------------------------------------------


def test_episode_seeds_are_deterministic_and_distinct():
    seeds = {spec.episode_seed(7, m, i) for m in ("hesitant", "sudden_stop") for i in range(200)}
    assert len(seeds) == 400 and all(0 <= s < 2**31 for s in seeds)
    assert spec.episode_seed(7, "hesitant", 3) == spec.episode_seed(7, "hesitant", 3) != spec.episode_seed(8, "hesitant", 3)


def test_batch_keys_are_the_single_episode_keys():
    import jax

    keys = np.asarray(batch._keys([5, 2**31 - 1]))
    np.testing.assert_array_equal(keys[1], np.asarray(jax.random.PRNGKey(2**31 - 1)))


def test_plan_batches_skips_done_episodes():
    cfg = spec.EvalConfig(spec.AgentSpec.of("x"), ("hesitant", "none"), 5, 1)
    tasks = batch.plan_batches(cfg, {("hesitant", 1), ("none", 0), ("none", 1), ("none", 2)}, 2)
    assert [(t.mode, t.episodes) for t in tasks] == [("hesitant", (0, 2)), ("hesitant", (3, 4)), ("none", (3, 4))]
    assert tasks[0].seeds == (spec.episode_seed(1, "hesitant", 0), spec.episode_seed(1, "hesitant", 2))


def test_parse_set_and_modes():
    assert spec.parse_set(["rho_h=0.1", "n_particles=8", "use_conditional_reset=False", "name=x"]) == {
        "rho_h": 0.1, "n_particles": 8, "use_conditional_reset": False, "name": "x"}  # fmt: skip
    assert spec.parse_modes("all") == MODES
    assert spec.parse_modes("none,hesitant,none") == ("none", "hesitant")
    with pytest.raises(ValueError, match="bogus"):
        spec.parse_modes("hesitant,bogus")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        spec.parse_set(["rho_h"])


def test_ablation_grid_runs_shared_configs_once():
    cfgs = sweeps.ablation_configs()
    assert len(cfgs) == 8 and len(sweeps.ablation_rows()) == 9
    assert cfgs["rho_h=0.3_b0=0.8_no_reset"] == {"rho_h": 0.3, "b0": 0.8, "use_conditional_reset": False}
    with pytest.raises(ValueError, match="rho_h"):
        sweeps.ablate("/nonexistent", extra={"rho_h": 0.5})


# ---- store -------------------------------------------------------------------------------------


def test_values_read_back_exactly():
    row = {c: 0 for c in store.COLUMNS} | {"agent": "a", "mode": "hesitant", "ped_mode": "hesitant",
           "pass_time_s": np.float32(8.1), "min_distance_m": np.float32(np.inf), "min_ttc_s": np.float32(1 / 3)}  # fmt: skip
    back = store.canonical([row])[0]
    assert back["min_distance_m"] == math.inf and back["min_ttc_s"] == float(str(np.float32(1 / 3)))
    assert store.canonical([back]) == [back]


def test_identity_mismatch_names_what_differs(tmp_path):
    cfg = {"agent": "a", "episodes_per_mode": 120, "agent_params": {"belief": {"b0": 0.8}}}
    assert store.check_identity(tmp_path, cfg) is None
    store.write_manifest(tmp_path, {"config": cfg})
    assert store.check_identity(tmp_path, cfg)["config"] == cfg
    with pytest.raises(store.RunMismatch) as err:
        store.check_identity(tmp_path, cfg | {"episodes_per_mode": 2, "agent_params": {"belief": {"b0": 0.2}}})
    msg = str(err.value)
    assert "episodes_per_mode: 120 there vs 2 now" in msg and "agent_params.belief.b0: 0.8 there vs 0.2 now" in msg


def test_batches_without_a_manifest_are_refused(tmp_path):
    (tmp_path / "batches").mkdir()
    (tmp_path / "batches" / "hesitant-00000-00001.csv").write_text(",".join(store.COLUMNS) + "\n")
    with pytest.raises(store.RunMismatch, match="no manifest"):
        store.check_identity(tmp_path, {})


def test_folder_lock_refuses_a_live_owner_and_takes_over_a_dead_one(tmp_path):
    with store.FolderLock(tmp_path):
        with pytest.raises(store.RunMismatch, match="another run"):
            store.FolderLock(tmp_path).__enter__()
    assert not (tmp_path / ".lock").exists()
    import socket

    (tmp_path / ".lock").write_text(f"{socket.gethostname()} {2**22 + 12345}")  # no such pid
    with store.FolderLock(tmp_path):
        assert (tmp_path / ".lock").read_text() == f"{socket.gethostname()} {os.getpid()}"


# ---- report ------------------------------------------------------------------------------------


def test_cells_show_the_paper_beside_ours():
    ours = {"mean": 0.05, "se": 0.01, "n": 600}
    assert report.cell(ours, [0.053, 0.010]) == "0.050 ± 0.010 (0.053 ± 0.010)"
    assert report.cell(None, None) == "- (-)"
    assert report.cell(ours, None, with_paper=False) == "0.050 ± 0.010"
    assert report.cell(ours, [0.053, 0.01], tex=True) == r"$0.050 \pm 0.010$ {\scriptsize ($0.053 \pm 0.010$)}"


def test_paper_reference_finds_the_right_rows():
    aif = {"belief": {"b0": 0.8, "use_conditional_reset": True}, "hyp": {"rho_h": 0.3, "use_hypothesis_injection": True}}
    ref, where = report.paper_reference("active_inference", aif)
    assert ref["all"]["collision_rate"] == [0.053, 0.01] and "rho_H = 0.3" in where
    # the paper's "ours" row is its ablation row (0.3, 0.8)
    assert ref["hesitant"] == report.paper_baseline("active_inference")["hesitant"]
    aif["belief"]["use_conditional_reset"] = False
    assert report.paper_reference("active_inference", aif)[0] is None
    assert report.paper_reference("reactive", None)[0]["deceptive_accelerating"]["pass_time_s"] is None
    assert report.paper_reference("cruise", None)[0] is None


def _paper_as_summary(metrics_row):
    return {m: (None if v is None else {"mean": v[0], "se": v[1], "n": 600}) for m, v in metrics_row.items()}


def test_the_papers_own_numbers_satisfy_the_orderings():
    base = {a: {"all": _paper_as_summary(report.paper_baseline(a)["all"])} for a in registry.AGENTS}
    rho = [{"all": _paper_as_summary(report.paper_ablation(r, 0.8)["all"])} for r in sweeps.RHO_SWEEP]
    b0 = [{"all": _paper_as_summary(report.paper_ablation(0.3, b)["all"])} for b in sweeps.B0_SWEEP]
    assert [c["holds"] for c in report.orderings(base, rho, b0)] == [True, True, True]
    rho[1] = None
    assert report.orderings(base, rho, b0)[1]["holds"] is None
    assert "not run" in report.orderings_md(report.orderings(base, rho, b0))
    assert report.falls([0.5, 0.0, 0.0]) == "ties" and report.falls([0.1, 0.2]) is False


def test_ablation_table_layout():
    summaries = {label: {"all": _paper_as_summary(report.paper_ablation(r, b)["all"])} if reset else None
                 for _, label, r, b, reset in sweeps.ablation_rows()}  # fmt: skip
    md, tex = report.ablation_table(sweeps.ablation_rows(), summaries, "all")
    assert md.count("\n| 0.3 | 0.8 | on |") == 2 and "| 0.3 | 0.8 | off | 0 | 0 | - | - |" in md
    assert "0.095 ± 0.012 (0.095 ± 0.012)" in md
    assert tex.count(r"\midrule") == 3 and r"$\rho_H$" in tex and r"\begin{tabular}" in tex


def test_sweep_files_hold_the_tables_and_the_orderings(tmp_path):
    # the paper's own numbers as our summaries: every ordering holds, pooled tables come first
    configs = sweeps.ablation_rows()
    ablation = {label: {m: _paper_as_summary(v) for m, v in report.paper_ablation(r, b).items()}
                for _, label, r, b, reset in configs if reset}  # fmt: skip
    baseline = {a: {m: _paper_as_summary(v) for m, v in report.paper_baseline(a).items()} for a in registry.AGENTS}
    md = report.write_ablation_tables(tmp_path, configs, ablation, MODES)
    assert md.startswith("### Influence of B0 and ρ_H (All (5 modes pooled))") and md.count("### ") == 6
    assert (tmp_path / "ablation.tex").read_text().count(r"\begin{table*}") == 6
    assert report.write_baseline_tables(tmp_path, baseline).count("| Ours |") == 6
    run = SimpleNamespace(rows=[{}] * 5, manifest={"status": "complete", "execution": {"wall_s": 2.0, "episodes_per_s": 2.5}})
    totals = {"wall_s": 2.0, "episodes": 5, "compile_s": 1.0, "n_compiles": 1, "xla_compiles": 3,
              "xla_cache_hits": 0, "compute_s_per_episode": 0.1}
    text = report.reproduction_md(baseline, ablation, configs, {"ablation/x": run}, wall_s=2.0, totals=totals,
                                  estimate_s=3600.0, episodes_per_mode=1, extra={}, workers=1)  # fmt: skip
    assert text.count("| yes |") == 3 and "| ablation/x | complete | 5 | 2 | 2.500 |" in text


@pytest.fixture(scope="module")
def full_and_early():
    """jit of (metrics of the full episode, early-stopping outcome) of each key (B,), one episode after
    another (``lax.map``, as the harness runs them); the world is an argument, so one compile serves
    every mode. The agent models the world of mode random, as in the harness."""
    import jax

    from aifdrive.evaluation import rollout
    from aifdrive.world.params import make_params

    agent = registry.make("reactive", make_params("random"), n_policies=16)
    n = int(make_params("random").max_steps)

    def full(key, env):
        return rollout.metrics(rollout.episode(key, agent, env, keep_info=False, max_steps=n), env)

    def early(key, env):
        return rollout.outcome(key, agent, env, max_steps=n)

    return jax.jit(lambda keys, env: (jax.lax.map(lambda k: full(k, env), keys), jax.lax.map(lambda k: early(k, env), keys)))


@pytest.mark.parametrize("mode", ["sudden_appearance", "none"])
def test_early_stopping_outcome_equals_the_metrics_of_the_full_episode(full_and_early, mode):
    # the harness runs rollout.outcome (a while_loop that stops at the end); tables must not depend on it
    from aifdrive.world.params import make_params

    full, short = full_and_early(batch._keys(range(3)), make_params(mode))
    assert set(full) == set(short)
    for name in full:
        np.testing.assert_allclose(np.asarray(short[name]), np.asarray(full[name]), equal_nan=True, err_msg=name)
