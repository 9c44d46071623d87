"""Where batches run: an executor maps a picklable ``fn`` over tasks and yields results as they finish.

    with make_executor("local", workers=2) as ex:
        for task, result in ex.map_unordered(fn, tasks): ...

- ``inline`` (workers = 0): this process, in order. For tests and debugging.
- ``local``: a pool of worker processes started with ``spawn`` (JAX is not fork-safe). Worker processes
  live as long as the executor, so module-level caches in ``fn``'s module (compiled functions) are
  reused across tasks: each worker compiles once per configuration.
- ``ray``: one Ray actor per worker (``pip install -e ".[ray]"``), on this machine or a cluster
  (``address="auto"`` inside a cluster, ``"ray://head:10001"`` from outside). Every node needs the same
  aifdrive installed; results come back to this process, which alone writes files.

Every worker runs ``worker_setup`` first: single-threaded XLA (one worker per core is the parallelism)
and JAX's persistent compilation cache, so a restarted run or a second worker loads compiled code
instead of compiling again. A local worker also ends when its parent does (``exit_with_parent``), even
when the parent is killed with SIGKILL in the middle of a batch.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Protocol

BACKENDS = ("local", "ray")


def default_workers() -> int:
    """One per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def default_cache_dir() -> str:
    """JAX's persistent compilation cache: ``$AIFDRIVE_JAX_CACHE`` or ``~/.cache/aifdrive/jax``."""
    return os.environ.get("AIFDRIVE_JAX_CACHE") or str(Path.home() / ".cache" / "aifdrive" / "jax")


def worker_setup(single_thread: bool = True, cache_dir: str | None = None, parent_pid: int | None = None) -> None:
    """Run in each worker before its first computation (XLA reads its flags when the backend starts).
    ``parent_pid``: the process that started this worker, whose end ends this worker too."""
    if parent_pid is not None:
        exit_with_parent(parent_pid)
    if single_thread:
        flags = os.environ.get("XLA_FLAGS", "")
        if "intra_op_parallelism_threads" not in flags:
            os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1".strip()
    enable_compilation_cache(cache_dir)


def exit_with_parent(parent_pid: int, poll_s: float = 0.2) -> threading.Thread:
    """End this process within ``poll_s`` of ``parent_pid`` ending (its parent pid then changes).

    A thread that polls ``os.getppid()``, rather than Linux's ``prctl(PR_SET_PDEATHSIG)``: the death
    signal fires when the *thread* that forked the child ends, and a process pool starts workers from
    whichever thread submits first; it also misses a parent that died before the child set it. The
    poll has neither problem, works beyond Linux, and a pool worker that only waits on its task queue
    would otherwise notice its parent's death only after the batch it is running (minutes) ends. XLA
    releases the GIL while it computes, so the thread runs during a batch too. Nothing is lost by the
    hard exit: workers write no files (the parent alone does)."""

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    t = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    t.start()
    return t


CACHE_MAX_BYTES = 4 * 2**30  # least recently used entries go beyond this


def enable_compilation_cache(cache_dir: str | None = None) -> None:
    """Turn on the persistent cache unless the caller configured one ("" disables it). Call it before the
    first compilation of the process. A size limit turns on JAX's file lock around every read and write of the
    cache (without one, a worker can read an entry that another is half-way through writing), so workers and
    processes share one folder safely."""
    import jax

    cache_dir = default_cache_dir() if cache_dir is None else cache_dir
    if not cache_dir or jax.config.jax_compilation_cache_dir:
        return
    stamp_unlocked_entries(cache_dir)
    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)  # only what is worth keeping


def stamp_unlocked_entries(cache_dir: str) -> int:
    """Give each entry that a cache without a size limit wrote (``<key>-cache`` without ``<key>-atime``) an
    access time, which JAX's size-limited cache reads for every entry when it evicts (a missing one makes each
    write fail). Returns how many it stamped."""
    n = 0
    for entry in Path(cache_dir).glob("*-cache"):
        atime = entry.with_name(entry.name[: -len("-cache")] + "-atime")
        if not atime.exists():
            atime.write_bytes(time.time_ns().to_bytes(8, "little"))
            n += 1
    return n


class Executor(Protocol):
    workers: int

    def map_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        """(task, fn(task)) pairs as they finish; stopping the iteration cancels the tasks not started."""

    def close(self) -> None: ...


class _Base:
    workers = 1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        pass


class InlineExecutor(_Base):
    """In this process, one task after another."""

    workers = 0

    def __init__(self, cache_dir: str | None = None):
        enable_compilation_cache(cache_dir)

    def map_unordered(self, fn, tasks):
        for t in tasks:
            yield t, fn(t)


class LocalExecutor(_Base):
    """A spawn-started process pool; at most ``workers`` tasks in flight, so stopping early wastes little."""

    def __init__(self, workers: int, cache_dir: str | None = None):
        self.workers = max(1, int(workers))
        self._pool = ProcessPoolExecutor(
            max_workers=self.workers, mp_context=get_context("spawn"), initializer=worker_setup,
            initargs=(True, cache_dir, os.getpid()),
        )

    def map_unordered(self, fn, tasks):
        it = iter(tasks)
        running: dict = {}
        try:
            while True:
                while len(running) < self.workers:
                    t = next(it, _END)
                    if t is _END:
                        break
                    running[self._pool.submit(fn, t)] = t
                if not running:
                    return
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for f in done:
                    yield running.pop(f), f.result()
        finally:
            for f in running:
                f.cancel()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


_END = object()


class RayExecutor(_Base):
    """One actor per worker (each keeps its compiled functions); ``address`` None starts a local Ray."""

    def __init__(self, workers: int, address: str | None = None, cache_dir: str | None = None):
        try:
            import ray
        except ImportError:
            raise ValueError('the ray backend needs Ray: pip install -e ".[ray]"') from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            kw = {"address": address} if address else {"num_cpus": max(1, int(workers)), "include_dashboard": False}
            ray.init(log_to_driver=False, **kw)
        self.workers = max(1, int(workers))
        actor = ray.remote(num_cpus=1)(_RayWorker)
        self._actors = [actor.remote(cache_dir) for _ in range(self.workers)]

    def map_unordered(self, fn, tasks):
        ray = self._ray
        it = iter(tasks)
        idle = list(self._actors)
        running: dict = {}
        try:
            while True:
                while idle:
                    t = next(it, _END)
                    if t is _END:
                        break
                    a = idle.pop()
                    running[a.run.remote(fn, t)] = (a, t)
                if not running:
                    return
                done, _ = ray.wait(list(running), num_returns=1)
                a, t = running.pop(done[0])
                idle.append(a)
                yield t, ray.get(done[0])
        finally:
            for ref in running:
                ray.cancel(ref)

    def close(self) -> None:
        for a in self._actors:
            self._ray.kill(a)
        self._actors = []
        if self._started:
            self._ray.shutdown()


class _RayWorker:
    def __init__(self, cache_dir):
        worker_setup(True, cache_dir)

    def run(self, fn, task):
        return fn(task)


def make_executor(backend: str = "local", workers: int | None = None, address: str | None = None,
                  cache_dir: str | None = None) -> Executor:  # fmt: skip
    """``workers`` None: one per core; 0 with the local backend: this process (no pool)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    if workers is not None and workers < 0:
        raise ValueError(f"workers must be >= 0; got {workers}")
    if address and backend != "ray":
        raise ValueError("--address needs --backend ray")
    n = default_workers() if workers is None else workers
    if backend == "ray":
        return RayExecutor(max(1, n), address=address, cache_dir=cache_dir)
    return InlineExecutor(cache_dir) if n == 0 else LocalExecutor(n, cache_dir)
