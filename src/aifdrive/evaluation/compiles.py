"""How many XLA compilations this process asked for, how long they took, and how many the persistent cache
served: counted from JAX's own monitoring events, so every compilation counts (also those outside the batch
function), and a run's manifest can say what compiling cost it.

    before = compiles.snapshot()
    ...                                    # anything that compiles
    compiles.since(before)                 # {"n": 3, "s": 12.4, "cache_hits": 1}

``n`` counts backend compilations, a persistent-cache hit included (XLA then loads instead of compiling);
``s`` is their wall time.
"""

from __future__ import annotations

import threading

_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
_CACHE_HIT = "/jax/compilation_cache/cache_hits"
_LOCK = threading.Lock()
_COUNTS = {"n": 0, "s": 0.0, "cache_hits": 0}
_INSTALLED = False


def _on_duration(event: str, duration_s: float, **_) -> None:
    if event == _BACKEND_COMPILE:
        with _LOCK:
            _COUNTS["n"] += 1
            _COUNTS["s"] += float(duration_s)


def _on_event(event: str, **_) -> None:
    if event == _CACHE_HIT:
        with _LOCK:
            _COUNTS["cache_hits"] += 1


def install() -> None:
    """Start counting (once per process; later calls do nothing)."""
    global _INSTALLED
    with _LOCK:
        if _INSTALLED:
            return
        _INSTALLED = True
    from jax import monitoring

    monitoring.register_event_duration_secs_listener(_on_duration)
    monitoring.register_event_listener(_on_event)


def snapshot() -> dict:
    """The counts so far in this process (counting starts now if it had not)."""
    install()
    with _LOCK:
        return dict(_COUNTS)


def since(before: dict) -> dict:
    """The counts since ``before`` (a ``snapshot``)."""
    now = snapshot()
    return {"n": now["n"] - before["n"], "s": round(now["s"] - before["s"], 3),
            "cache_hits": now["cache_hits"] - before["cache_hits"]}  # fmt: skip
