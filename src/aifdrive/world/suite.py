"""The scenario suite: named families of worlds, each a distribution over ``EnvParams`` from which every
episode draws a world of its own, with a train and a test split.

    world = episode_world("varied", "test", seed=1234, mode="hesitant")   # one episode's world
    seed = split_seed(episode_seed(0, "varied:hesitant", 7), "test")      # its integer seed

Families:
- ``paper``: the paper's world, exactly (appendix B); its splits differ in their seeds only.
- ``varied``: domain-randomised around it (``VARIED``, each range with its reason). Its train split never draws
  the upper part of three ranges (``HELD_OUT``: the truck's length, the walking speed, the ego's start speed),
  which the test split draws as well: test asks for the worlds that train saw and for some it did not.

Splits. An episode's integer seed is even in train and odd in test (``split_seed``), so the two never share an
episode; it comes from its own stream (``evaluation.spec.EvalConfig.episode_seed``), so no suite episode is
one of a plain run's, and tuning on a suite's train split leaves the plain runs unseen; its world is drawn from a generator seeded by that seed and the family's name, so it does not depend
on the batch it runs in. The empty road (mode ``none``) is a mode of the suite like the five behaviours;
``varied`` gives it ``EMPTY_WEIGHT`` times a behaviour mode's episodes: a third of all its episodes, as most
parked trucks hide nobody.
"""

from __future__ import annotations

import functools
import zlib
from typing import Callable, Mapping, NamedTuple

import numpy as np

from aifdrive.world.params import MODES, EnvParams, make_params

SPLITS = ("train", "test")
EMPTY_WEIGHT = 2.5  # none's episodes per behaviour mode's: 2.5 / (5 + 2.5) = a third of the episodes


class Range(NamedTuple):
    """A uniform range [lo, hi]; the train split draws from [lo, held_out_from) when that is set."""

    lo: float
    hi: float
    why: str
    held_out_from: float | None = None

    def draw(self, rng: np.random.Generator, split: str) -> float:
        hi = self.held_out_from if (split == "train" and self.held_out_from is not None) else self.hi
        return float(rng.uniform(self.lo, hi))


# Each range covers the paper's value; the reasons say where the bounds come from.
VARIED: dict[str, Range] = {
    "occ_length_m": Range(6.0, 16.0, "a van (6 m) to an articulated lorry's trailer (16 m); the paper's truck is 10 m",
                          held_out_from=14.0),
    "occ_width_m": Range(2.0, 6.0, "a car-width van (2 m) to a bus beside a shelter (6 m); the paper's 4 m"),
    "occ_cx_m": Range(2.0, 10.0, "the truck's centre 27-35 m ahead of the ego's start (the paper's 30 m): a pedestrian "
                                 "past it starts at least 30 m away, beyond every activation distance drawn here"),
    "ped_start_offset_m": Range(0.5, 3.5, "where the pedestrian waits past the truck's far end; the paper's 2 m"),
    "walk_scale": Range(0.6, 1.5, "walking speeds of 0.9-1.8 (slow) to 2.25-4.5 m/s (hurrying), around the "
                                  "paper's 1.5-3 m/s", held_out_from=1.3),
    "v_max_scale": Range(0.75, 1.25, "a pedestrian's top speed 3-6 to 5-10 m/s, around the paper's 4-8 m/s"),
    "a_max_scale": Range(0.75, 1.25, "accelerations 3-6 to 5-10 m/s^2, around the paper's 4-8 m/s^2"),
    "d_act_scale": Range(0.8, 1.2, "activation distances (the ego's distance at which a pedestrian starts) 20 % "
                                   "nearer or farther than the paper's"),
    "d_trig_scale": Range(0.8, 1.2, "the trigger distances of deceptive and turning-back pedestrians, likewise"),
    "hes_t_hesitate_hi_s": Range(0.5, 2.5, "a hesitation of up to 0.5-2.5 s; the paper's 1 s"),
    "hes_t_move_scale": Range(0.7, 1.3, "how long a hesitant pedestrian walks before hesitating, 30 % either way"),
    "hes_reverse_speed_mps": Range(0.2, 1.0, "a hesitant pedestrian's step back, 0.2-1 m/s; the paper's 0.5"),
    "ego_vx0_mps": Range(6.0, 14.0, "the ego arrives at 22-50 km/h: a street to an arterial road; the paper's "
                                    "10 m/s", held_out_from=12.5),
}
HELD_OUT = tuple(name for name, r in VARIED.items() if r.held_out_from is not None)
# The fields a suite run is broken down by (a world field each: the walking speed as its upper bound), with bin
# edges; in ``varied`` each last bin is the part of the range that train never draws.
BREAKDOWN = {
    "occ_length_m": (6.0, 8.5, 11.0, 14.0, 16.0),
    "ped_walk_speed_hi_mps": (1.8, 2.4, 3.0, 3.9, 4.5),
    "ego_vx0_mps": (6.0, 8.0, 10.0, 12.5, 14.0),
}


def _scaled(base: EnvParams, names: tuple[str, ...], factor: float) -> dict:
    return {n: getattr(base, n) * factor for n in names}


def _varied(rng: np.random.Generator, split: str, base: EnvParams) -> dict:
    """World overrides of one ``varied`` episode: every range of ``VARIED`` drawn once, in its order."""
    d = {name: r.draw(rng, split) for name, r in VARIED.items()}
    kerb_gap_m = base.road_right_edge_y_m - (base.occ_cy_m + 0.5 * base.occ_width_m)  # the paper's 0.25 m
    occ_cy = base.road_right_edge_y_m - kerb_gap_m - 0.5 * d["occ_width_m"]
    return {
        "occ_length_m": d["occ_length_m"], "occ_width_m": d["occ_width_m"], "occ_cx_m": d["occ_cx_m"], "occ_cy_m": occ_cy,
        "ped_start_x_mean_m": d["occ_cx_m"] + 0.5 * d["occ_length_m"] + d["ped_start_offset_m"],
        "ped_start_y_mean_m": occ_cy,
        **_scaled(base, ("ped_walk_speed_lo_mps", "ped_walk_speed_hi_mps"), d["walk_scale"]),
        **_scaled(base, ("ped_v_max_lo_mps", "ped_v_max_hi_mps"), d["v_max_scale"]),
        **_scaled(base, ("ped_a_max_lo_mps2", "ped_a_max_hi_mps2"), d["a_max_scale"]),
        **_scaled(base, tuple(f"{m}_d_act_{b}_m" for m in ("hes", "dec", "tb", "ss", "sa") for b in ("lo", "hi")),
                  d["d_act_scale"]),
        **_scaled(base, tuple(f"{m}_d_trig_{b}_m" for m in ("dec", "tb") for b in ("lo", "hi")), d["d_trig_scale"]),
        "hes_t_hesitate_hi_s": d["hes_t_hesitate_hi_s"],
        **_scaled(base, ("hes_t_move_lo_s", "hes_t_move_hi_s"), d["hes_t_move_scale"]),
        "hes_reverse_speed_mps": d["hes_reverse_speed_mps"],
        "ego_vx0_mps": d["ego_vx0_mps"],
    }  # fmt: skip


class Family(NamedTuple):
    doc: str
    overrides: Callable[[np.random.Generator, str, EnvParams], dict]  # (rng, split, base world) -> overrides
    empty_weight: float  # the empty road's episodes per behaviour mode's


FAMILIES: Mapping[str, Family] = {
    "paper": Family("the paper's world, exactly", lambda rng, split, base: {}, 1.0),
    "varied": Family("domain-randomised: the truck, the pedestrians and the ego's start speed (VARIED)", _varied,
                     EMPTY_WEIGHT),
}
DRAWN = {"paper": (), "varied": tuple(sorted(_varied(np.random.default_rng(0), "test", EnvParams())))}


def describe(doc: Mapping) -> str:
    """"; suite varied (test): ..." for a sweep's header when its ``doc`` names a suite, else ""."""
    if doc.get("suite") is None:
        return ""
    w = FAMILIES[doc["suite"]].empty_weight
    return (f"; suite {doc['suite']} ({doc['split']} split): every episode draws its own world"
            + (f", the empty road {w:g} times a mode's episodes" if w != 1.0 else ""))


def check(suite: str, split: str) -> None:
    """ValueError naming the parameter when ``suite`` or ``split`` is not one of the known ones."""
    if suite not in FAMILIES:
        raise ValueError(f"suite must be one of {', '.join(FAMILIES)}; got {suite!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}; got {split!r}")


def split_seed(seed: int, split: str) -> int:
    """An episode's integer seed in ``split``: ``seed`` with its lowest bit 0 in train, 1 in test."""
    return (int(seed) & ~1) | SPLITS.index(split)


def modes(suite: str) -> tuple[str, ...]:
    """The modes of a suite's episodes: the five behaviours and the empty road."""
    check(suite, "train")
    return (*MODES, "none")


def n_episodes(suite: str, mode: str, episodes_per_mode: int) -> int:
    """Episodes of ``mode`` in a run of ``episodes_per_mode``: the empty road's weighed by the family."""
    return max(1, round(episodes_per_mode * FAMILIES[suite].empty_weight)) if mode == "none" else episodes_per_mode


def episode_world(suite: str, split: str, seed: int, mode: str, world: Mapping | None = None) -> EnvParams:
    """The world of the episode with integer seed ``seed`` (its ``split_seed``) and ``mode``: the paper's world
    with the fixed overrides ``world``, then the family's draw (seeded by ``seed`` and the family's name).
    ValueError when ``world`` fixes a field that the family draws. Kept once drawn (``EnvParams`` is frozen): a
    run's outputs ask again for every episode's world after each batch."""
    return _episode_world(suite, split, int(seed), mode, tuple(sorted(dict(world or {}).items())))


@functools.lru_cache(maxsize=100_000)
def _episode_world(suite: str, split: str, seed: int, mode: str, fixed: tuple) -> EnvParams:
    check(suite, split)
    clash = sorted(set(dict(fixed)) & set(DRAWN[suite]))
    if clash:
        raise ValueError(f"world parameter {clash[0]} is drawn by suite {suite!r}; do not also set it")
    base = make_params(mode, **dict(fixed))
    rng = np.random.default_rng([seed, zlib.crc32(suite.encode())])
    return base.replace(**FAMILIES[suite].overrides(rng, split, base))
