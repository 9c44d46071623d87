"""Batches of worlds: one ``EnvParams`` whose every leaf has a leading episode axis (B,), so that each episode
of a batch runs in a world of its own (mapped over like the episodes' keys, ``evaluation.batch``).

    worlds = draw(seed=0, n=8, dist={"occ_length_m": (6.0, 16.0), "mode": ["hesitant", "sudden_stop"]})
    worlds = repeat(make_params("hesitant"), 8)   # one world, eight times

Every world of a batch is built from Python numbers first, so a bad value is refused with its field named
before any compute starts. Leaves are float32 (int32 for integer fields) whatever the values, so that every
batch of one size has one signature and a compiled batch function serves them all. Static fields (those that
change code paths: ``ego_point_mass``) are the batch's, one value for all its worlds.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any, Mapping, Sequence

import numpy as np

from aifdrive.world.params import EnvParams, mode_id

_INT_FIELDS = {f.name for f in fields(EnvParams) if f.type in (int, "int")}
_STATIC_FIELDS = tuple(f.name for f in fields(EnvParams) if f.metadata.get("static"))


def _leaf(name: str, values: Sequence) -> np.ndarray:
    return np.asarray(values, dtype=np.int32 if name in _INT_FIELDS else np.float32)


def stack(worlds: Sequence[EnvParams]) -> EnvParams:
    """The worlds as one batch (leaves (B,)). ValueError when they differ in a static field."""
    if not worlds:
        raise ValueError("a batch of worlds needs at least one world")
    for name in _STATIC_FIELDS:
        values = {getattr(w, name) for w in worlds}
        if len(values) > 1:
            raise ValueError(f"{name} must be the same in every world of a batch (it changes the compiled code); "
                             f"got {sorted(values)}")  # fmt: skip
    first = worlds[0]
    return EnvParams(**{
        f.name: getattr(first, f.name) if f.name in _STATIC_FIELDS else _leaf(f.name, [getattr(w, f.name) for w in worlds])
        for f in fields(EnvParams)
    })  # fmt: skip


def repeat(env: EnvParams, n: int) -> EnvParams:
    """``env`` as a batch of ``n`` identical worlds."""
    if n < 1:
        raise ValueError(f"n must be >= 1; got {n}")
    return stack([env] * n)


def size(worlds: EnvParams) -> int:
    """B, the number of worlds of a batch."""
    return int(np.shape(worlds.dt_s)[0])


def unstack(worlds: EnvParams) -> list[EnvParams]:
    """The batch's worlds, each with Python numbers (validated as any world built by hand)."""
    out = []
    for i in range(size(worlds)):
        kw = {}
        for f in fields(EnvParams):
            v = getattr(worlds, f.name)
            kw[f.name] = v if f.name in _STATIC_FIELDS else (int(v[i]) if f.name in _INT_FIELDS else float(v[i]))
        out.append(EnvParams(**kw))
    return out


def draw(seed: int, n: int, dist: Mapping[str, Any], base: EnvParams | None = None) -> EnvParams:
    """``n`` worlds, each ``base`` (the paper's world by default) with every field of ``dist`` drawn anew:
    a pair ``(lo, hi)`` draws uniformly from [lo, hi] (integers for an integer field), a list picks one of its
    values (mode names allowed for ``mode``). The same ``seed`` gives the same worlds. ValueError naming the
    field when a drawn world is out of its ranges, or the distribution is malformed."""
    if n < 1:
        raise ValueError(f"n must be >= 1; got {n}")
    if not 0 <= seed < 2**63:
        raise ValueError(f"seed must be in [0, 2^63); got {seed}")
    base = base or EnvParams()
    known = {f.name for f in fields(EnvParams)}
    rng = np.random.Generator(np.random.PCG64(seed))
    columns = {}
    for name in sorted(dist):  # sorted: the draws do not depend on the mapping's order
        spec = dist[name]
        if name not in known or name in _STATIC_FIELDS:
            raise ValueError(f"{name!r} is not a world parameter that can differ per episode")
        if isinstance(spec, list):
            if not spec:
                raise ValueError(f"{name}: a list of choices must not be empty")
            choices = [mode_id(v) for v in spec] if name == "mode" else spec
            columns[name] = [choices[i] for i in rng.integers(0, len(choices), n)]
        elif isinstance(spec, tuple) and len(spec) == 2:
            lo, hi = spec
            if not lo <= hi:
                raise ValueError(f"{name}: the range (lo, hi) needs lo <= hi; got {spec}")
            if name in _INT_FIELDS:
                columns[name] = [int(v) for v in rng.integers(int(lo), int(hi) + 1, n)]
            else:
                columns[name] = [float(v) for v in rng.uniform(lo, hi, n)]
        else:
            raise ValueError(f"{name}: give a (lo, hi) pair or a list of values; got {spec!r}")
    return stack([base.replace(**{k: v[i] for k, v in columns.items()}) for i in range(n)])

