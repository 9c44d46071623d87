"""One compiled program for every sweep point and every world: the agent's parameters and each episode's world
are data (``evaluation.batch``), and the persistent cache serves a second process."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from aifdrive.agents import active_inference
from aifdrive.agents.base import with_world
from aifdrive.evaluation import batch, spec
from aifdrive.world import worlds
from aifdrive.world.params import GEOMETRY_FIELDS, make_params

TINY = {"n_particles": 8, "n_policies": 8, "n_elites": 2}  # as the other tiny active-inference tests: one compile


def test_a_sweep_over_world_and_agent_parameters_compiles_the_batch_function_once():
    """5 truck lengths x 3 rho_H: 15 batches, one compilation (of anything) at most, in the first."""
    results = []
    for occ_length_m in (6.0, 8.0, 10.0, 12.0, 14.0):
        for rho_h in (0.0, 0.3, 0.8):
            agent = spec.AgentSpec.of("active_inference", {**TINY, "rho_h": rho_h})
            task = batch.BatchTask(agent, "sudden_stop", (0, 1), (11, 12), 2, (("occ_length_m", occ_length_m),))
            results.append(batch.run_batch(task))
    assert all(r["compile_s"] == 0.0 for r in results[1:])
    assert [r["xla"]["n"] for r in results[1:]] == [0] * 14  # nothing compiled again, not even a small helper
    assert len({(k, tuple(np.round(np.asarray(v, float), 4))) for r in results for k, v in r["outcomes"].items()}) > len(results[0]["outcomes"])


def test_each_episode_of_a_batch_runs_in_its_own_world():
    """A batch of drawn worlds (truck, start speed, mode): each episode's outcome is the one it has alone in its
    world, so the worlds are not mixed up, and they differ."""
    agent = spec.AgentSpec.of("rule_based").build()
    drawn = worlds.draw(7, 4, {"occ_length_m": (6.0, 16.0), "ego_vx0_mps": (4.0, 12.0),
                               "mode": ["hesitant", "sudden_stop", "none"]})  # fmt: skip
    seeds = [3, 4, 5, 6]
    together = batch.outcomes(agent, seeds, drawn, 90)["outcomes"]
    for i, world in enumerate(worlds.unstack(drawn)):
        alone = batch.outcomes(agent, [seeds[i]] * 4, worlds.repeat(world, 4), 90)  # the same program
        assert alone["compile_s"] == 0.0
        for k, v in together.items():
            np.testing.assert_array_equal(alone["outcomes"][k][0], v[i], err_msg=f"episode {i}, {k}")
    assert len(set(np.round(together["min_centre_distance_m"], 3))) > 1


def test_worlds_are_checked_before_any_compute():
    with pytest.raises(ValueError, match="occ_length_m"):
        worlds.draw(0, 3, {"occ_length_m": (-2.0, 5.0)})
    with pytest.raises(ValueError, match="ego_point_mass"):
        worlds.stack([make_params(), make_params(ego_point_mass=False)])
    with pytest.raises(ValueError, match="not a world parameter"):
        worlds.draw(0, 3, {"truck_colour": (0.0, 1.0)})
    assert worlds.draw(5, 3, {"occ_cx_m": (0.0, 9.0)}).occ_cx_m.tolist() == worlds.draw(5, 3, {"occ_cx_m": (0.0, 9.0)}).occ_cx_m.tolist()


def test_the_agent_sees_the_episodes_geometry_and_nothing_else():
    params = active_inference.make_params(**TINY)
    world = make_params("hesitant", occ_length_m=14.0, lane_width_m=3.2, ped_v_max_hi_mps=12.0, phantom_rate_per_step=0.1)
    seen = with_world(params, world).env
    assert all(getattr(seen, f) == getattr(world, f) for f in GEOMETRY_FIELDS)
    assert seen.ped_v_max_hi_mps == params.env.ped_v_max_hi_mps and seen.phantom_rate_per_step == 0.0
    assert seen.mode == params.env.mode  # the agent never knows the mode


_CACHE_SCRIPT = """
import sys
import jax, jax.numpy as jnp
from aifdrive.evaluation import compiles, executor
executor.enable_compilation_cache(sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
before = compiles.snapshot()
f = jax.jit(lambda x: jnp.cumsum(jnp.sin(x) @ x.T, axis=0) + {seed})
jax.block_until_ready(f(jnp.ones((64, 64))))
print(compiles.since(before)["cache_hits"])
"""


def test_the_persistent_cache_is_shared_by_concurrent_writers_and_a_later_process(tmp_path):
    script = textwrap.dedent(_CACHE_SCRIPT.format(seed=1))
    run = lambda: subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    first = [run(), run()]  # two writers of one entry at once
    outs = [p.communicate(timeout=120)[0] for p in first]
    assert all(p.returncode == 0 for p in first), outs
    later = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert later.returncode == 0, later.stderr
    assert int(later.stdout.split()[-1]) >= 1  # loaded, not compiled


def test_entries_of_a_cache_without_a_size_limit_get_an_access_time(tmp_path):
    from aifdrive.evaluation.executor import stamp_unlocked_entries

    (tmp_path / "jit_f-abc-cache").write_bytes(b"x")
    (tmp_path / "jit_g-def-cache").write_bytes(b"y")
    (tmp_path / "jit_g-def-atime").write_bytes((5).to_bytes(8, "little"))
    assert stamp_unlocked_entries(str(tmp_path)) == 1
    assert (tmp_path / "jit_f-abc-atime").exists() and (tmp_path / "jit_g-def-atime").read_bytes() == (5).to_bytes(8, "little")
