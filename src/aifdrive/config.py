"""Parameter dataclasses: ranged fields and validation shared by every parameter pytree.

A parameter class is a frozen dataclass registered with ``jax.tree_util.register_dataclass``.
Numeric fields are pytree leaves (so sweeps can vmap over them); fields marked ``static`` change
shapes or code paths and are pytree metadata. Constructing a class from concrete Python values
validates every field against its range and raises ``ValueError`` naming the field, before any compute.
An agent's parameters nest several such classes; ``route_overrides`` sets a field by its name alone.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import field, fields

import jax


def ranged(default, lo=-math.inf, hi=math.inf, *, open_lo=False, static=False, doc=""):
    """A field with its allowed range [lo, hi] (or (lo, hi] with ``open_lo``)."""
    return field(default=default, metadata={"range": (lo, hi), "open_lo": open_lo, "static": static, "doc": doc})


def is_concrete(obj) -> bool:
    """True when every field holds a plain Python value (a number, or text given by mistake), not a JAX
    array or tracer: then ``check_ranges`` applies."""
    return all(isinstance(getattr(obj, f.name), (int, float, str)) for f in fields(obj))


def _check_type(name: str, v, kind_of: str) -> None:
    """A field takes the kind it is declared as: a bool, an int (a shape or a count), or a number."""
    if kind_of == "bool":
        ok, kind = isinstance(v, bool), "true or false"
    elif kind_of == "int":
        ok, kind = isinstance(v, int) and not isinstance(v, bool), "an integer"
    else:
        ok, kind = isinstance(v, (int, float)) and not isinstance(v, bool), "a number"
    if not ok:
        raise ValueError(f"{name} must be {kind}; got {v!r}")


def check_ranges(obj) -> None:
    """Raise ValueError naming the first field of the wrong type or outside its allowed range."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        if "range" not in f.metadata:
            continue
        _check_type(f.name, v, f.type if isinstance(f.type, str) else f.type.__name__)
        if isinstance(v, bool):
            continue
        lo, hi = f.metadata["range"]
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{f.name} must be a finite number; got {v}")
        open_lo = f.metadata.get("open_lo")
        if (v <= lo if open_lo else v < lo) or v > hi:
            raise ValueError(f"{f.name} must be in {'(' if open_lo else '['}{lo}, {hi}]; got {v}")


def replace(obj, **changes):
    """``dataclasses.replace`` that names unknown fields instead of a TypeError. An integer given for a
    float field becomes a float, so that a leaf's dtype (and with it the compiled program) does not depend on
    how a value was spelt (``rho_h=0`` or ``rho_h=0.0``)."""
    types = {f.name: f.type if isinstance(f.type, str) else f.type.__name__ for f in fields(obj)}
    unknown = set(changes) - set(types)
    if unknown:
        raise ValueError(f"unknown {type(obj).__name__} field(s): {', '.join(sorted(unknown))}")
    changes = {k: float(v) if types[k] == "float" and type(v) is int else v for k, v in changes.items()}
    return dataclasses.replace(obj, **changes)


# short names for the paper's knobs
ALIASES = {"particles": "n_particles", "policies": "n_policies"}


class UnknownParameter(ValueError):
    """An override that names no parameter of the agent; ``name`` as it was given."""

    def __init__(self, name: str, agent: str = "agent"):
        super().__init__(f"unknown {agent} parameter {name!r}")
        self.name = name


def route_overrides(params, groups: tuple, overrides: dict):
    """Set each override (a field name, or one of ``ALIASES``) on the sub-parameter group of ``params``
    (one of ``groups``, each a field of ``params``) that has a field of that name."""
    by_group = {g: {} for g in groups}
    for given, value in overrides.items():
        key = ALIASES.get(given, given)
        owner = [g for g in groups if key in {f.name for f in fields(getattr(params, g))}]
        if not owner:
            raise UnknownParameter(given)
        by_group[owner[0]][key] = value
    return replace(params, **{g: replace(getattr(params, g), **kw) for g, kw in by_group.items() if kw})


def register(cls):
    """Register a frozen parameter dataclass as a pytree (static fields as metadata)."""
    static = [f.name for f in fields(cls) if f.metadata.get("static")]
    data = [f.name for f in fields(cls) if not f.metadata.get("static")]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=static)


def to_dict(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}
