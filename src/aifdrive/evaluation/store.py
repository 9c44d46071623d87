"""The on-disk record of an evaluation run, built so that nothing is lost and nothing is mixed up.

    DIR/manifest.json      the run's identity (``config``) and how it ran; written before any episode
    DIR/batches/*.csv      one file per finished batch, written atomically the moment it finishes
    DIR/episodes.csv       every finished episode, merged from the batch files (rewritten atomically)
    DIR/.lock              the process that owns the folder (one writer at a time; see FolderLock)

A restarted run reads the batch files, skips their episodes and runs the rest. A run whose ``config``
differs from the one in DIR/manifest.json is refused with the differing keys named.

Values are stored as text and every number the summaries see is read back from that text, so a
resumed run and an uninterrupted one summarise bit-identical inputs.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import os
import socket
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from aifdrive import io as aio

# the paper's MD (centre to centre) and the ego's use of the oncoming lane (metrics' glossary)
LANE_AND_CENTRE_COLUMNS = ("min_centre_distance_m", "max_y_m", "oncoming_lane_s")
COLUMNS = (
    "agent", "mode", "episode", "seed", "collided", "passed", "timed_out", "pass_time_s",
    "min_distance_m", "min_ttc_s", "n_steps", "ped_mode", *LANE_AND_CENTRE_COLUMNS, "mean_plan_ms", "batch_size",
)  # fmt: skip
TEXT_COLUMNS = {"agent", "mode", "ped_mode"}
INT_COLUMNS = {"episode", "seed", "collided", "passed", "timed_out", "n_steps", "batch_size"}
TIMING_COLUMNS = ("mean_plan_ms", "batch_size")  # how it ran, not what happened: may differ on a rerun


class RunMismatch(ValueError):
    """DIR holds a run with other arguments."""


def format_value(v: Any) -> str:
    """Shortest text that reads back to the same value (float32 results keep their 7-9 digits)."""
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(float(v)) if isinstance(v, (float, np.float64)) else str(v)  # np.float32: shortest repr
    return str(v)


def parse_row(raw: Mapping[str, str]) -> dict:
    out: dict = {}
    for k, v in raw.items():
        out[k] = v if k in TEXT_COLUMNS else (int(v) if k in INT_COLUMNS else float(v))
    return out


def rows_to_csv(rows: Sequence[Mapping]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([format_value(r[c]) for c in COLUMNS])
    return buf.getvalue()


def csv_to_rows(text: str) -> list[dict]:
    return [parse_row(r) for r in csv.DictReader(io.StringIO(text))]


def canonical(rows: Sequence[Mapping]) -> list[dict]:
    """Rows as they will read back from disk (the form every summary is computed from)."""
    return csv_to_rows(rows_to_csv(rows))


# ---- the batch files ---------------------------------------------------------------------------


def batch_path(run_dir: Path, mode: str, episodes: Sequence[int]) -> Path:
    return Path(run_dir) / "batches" / f"{mode}-{min(episodes):05d}-{max(episodes):05d}.csv"


def write_batch(run_dir: Path, rows: Sequence[Mapping]) -> Path:
    """One finished batch (rows of one mode), atomically."""
    modes = {r["mode"] for r in rows}
    assert len(modes) == 1, modes
    return aio.atomic_write_text(batch_path(run_dir, modes.pop(), [r["episode"] for r in rows]), rows_to_csv(rows))


def read_batches(run_dir: Path) -> list[dict]:
    """Every episode of the finished batches (temporary files, named ``.*``, are not batches). Raises
    RunMismatch for a batch file without every column of ``COLUMNS`` (written by an older version):
    its episodes cannot be merged with new ones."""
    rows: dict[tuple, dict] = {}
    for p in sorted((Path(run_dir) / "batches").glob("[!.]*.csv")):
        text = p.read_text(encoding="utf-8")
        missing = [c for c in COLUMNS if c not in next(csv.reader(io.StringIO(text)), [])]
        if missing:
            raise RunMismatch(f"{p} has no column {', '.join(missing)} (written by an older aifdrive); finish that "
                              "run with its revision (manifest.json git_revisions) or use another --out")  # fmt: skip
        for r in csv_to_rows(text):
            rows.setdefault((r["mode"], r["episode"]), r)
    return list(rows.values())


def sort_rows(rows: Iterable[Mapping], modes: Sequence[str]) -> list[dict]:
    order = {m: i for i, m in enumerate(modes)}
    return sorted(rows, key=lambda r: (order.get(r["mode"], len(order)), r["mode"], r["episode"]))


def write_episodes_csv(run_dir: Path, rows: Sequence[Mapping]) -> Path:
    return aio.atomic_write_text(Path(run_dir) / "episodes.csv", rows_to_csv(rows))


# ---- identity and ownership --------------------------------------------------------------------


def jsonable(obj: Any) -> Any:
    """JSON round trip (tuples become lists, NumPy numbers plain ones): the form configs are compared in."""
    return json.loads(json.dumps(aio.to_jsonable(obj)))


def _flatten(d: Any, prefix: str = "") -> dict:
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out or {prefix.rstrip("."): {}}
    return {prefix.rstrip("."): d}


def config_differences(stored: Mapping, wanted: Mapping) -> list[str]:
    """``"key: stored vs wanted"`` for each (flattened) key that differs."""
    a, b = _flatten(jsonable(stored)), _flatten(jsonable(wanted))
    return [f"{k}: {a.get(k, '(absent)')!r} there vs {b.get(k, '(absent)')!r} now" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def read_manifest(run_dir: Path) -> dict | None:
    p = Path(run_dir) / "manifest.json"
    return json.loads(p.read_text(encoding="utf-8")) if p.exists() else None


def check_identity(run_dir: Path, config: Mapping, derived: Sequence[str] = ()) -> dict | None:
    """The stored manifest when DIR already holds this run (None when DIR is new); raise RunMismatch
    naming the differences when it holds another, or batches without a manifest. ``derived``: keys that
    come from the code rather than the arguments (a hint is added when only those differ)."""
    run_dir = Path(run_dir)
    stored = read_manifest(run_dir)
    if stored is None:
        if any((run_dir / "batches").glob("[!.]*.csv")):
            raise RunMismatch(f"{run_dir} has batch results but no manifest.json; refusing to mix runs (use another --out)")
        return None
    diffs = config_differences(stored.get("config", {}), config)
    if diffs:
        code = derived and all(d.split(".", 1)[0].split(":", 1)[0] in derived for d in diffs)
        hint = ("the code's defaults changed since that run: use another --out, or its revision "
                "(manifest.json) to resume" if code else "use another --out, or the same arguments to resume")  # fmt: skip
        raise RunMismatch(f"{run_dir} holds a run with other arguments ({'; '.join(diffs)}); {hint}")
    return stored


def adopt_batches(run_dir: Path, src_dir: Path, config: Mapping) -> dict | None:
    """Copy ``src_dir``'s finished batches into the new run folder ``run_dir`` when ``src_dir`` holds a run of
    exactly ``config``; returns the manifest to resume from (the source's, its execution account marked
    ``reused_from``), or None when there is nothing to take over."""
    src = read_manifest(src_dir)
    if src is None or config_differences(src.get("config", {}), config):
        return None
    batches = sorted((Path(src_dir) / "batches").glob("[!.]*.csv"))
    if not batches:
        return None
    for p in batches:  # each one atomic: a kill leaves whole batches, which a rerun resumes from
        aio.atomic_write_text(Path(run_dir) / "batches" / p.name, p.read_text(encoding="utf-8"))
    return {**src, "execution": {**src.get("execution", {}), "reused_from": str(Path(src_dir).resolve())}}


def write_manifest(run_dir: Path, manifest: Mapping) -> Path:
    return aio.write_json(Path(run_dir) / "manifest.json", manifest)


class FolderLock:
    """``DIR/.lock``, held with ``flock`` while a process writes DIR, and naming that process (host, pid).

    The kernel drops an flock when its process dies, however it dies (SIGKILL included), so the lock of
    a killed run never blocks the restart, and a reused pid cannot keep one alive. The file itself may
    remain after a kill; it is only a name for the message. Its descriptor is not inherited by workers
    (Python opens files non-inheritable), so no child can hold a dead run's lock.
    """

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / ".lock"
        self.owner = f"{socket.gethostname()} {os.getpid()}"
        self._fd: int | None = None

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(3):
            fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                holder = self._read() or "unknown"
                raise RunMismatch(f"{self.path.parent} is being written by another run ({holder}); "
                                  "wait for it to end") from None  # fmt: skip
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # its holder ended and removed it between our open and our lock: try the new one
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, self.owner.encode())
            self._fd = fd
            return self
        raise RunMismatch(f"could not take {self.path}")

    def __exit__(self, *exc):
        if self._fd is not None:
            self.path.unlink(missing_ok=True)  # before the unlock: one who opened it meanwhile sees the inode go
            os.close(self._fd)
            self._fd = None

    def _read(self) -> str:
        try:
            return self.path.read_text().strip()
        except OSError:
            return ""


@contextmanager
def own(run_dir: Path, *subfolders: str) -> Iterator[FolderLock]:
    """Hold DIR's ``FolderLock``, having removed the temporary files that killed writers left in DIR and
    its ``subfolders`` (safe only now: no other writer can have one in flight)."""
    with FolderLock(run_dir) as lock:
        for folder in (Path(run_dir), *(Path(run_dir) / s for s in subfolders)):
            aio.remove_temporaries(folder)
        yield lock
