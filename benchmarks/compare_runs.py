"""Compare the per-episode rows of two result trees (e.g. ``results/`` against a regenerated copy): for every
``episodes.csv`` under A with a counterpart under B, how many rows are identical (timing columns aside), which
episodes changed their outcome or step count, and the pooled CR, timeouts and PT of both, with the change of
CR against one standard error of a rate over that many runs.

    python benchmarks/compare_runs.py results/frontier runs/frontier_again
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

TIMING = {"mean_plan_ms", "batch_size"}
OUTCOME = ("collided", "passed", "timed_out", "n_steps")


def _rows(path: Path) -> dict:
    with path.open() as f:
        return {(r["mode"], r["episode"]): r for r in csv.DictReader(f)}


def _pooled(rows) -> tuple[int, float, int, float]:
    rows = list(rows)
    passed = [float(r["pass_time_s"]) for r in rows if r["passed"] in ("1", "True")]
    collided = sum(r["collided"] in ("1", "True") for r in rows)
    timeouts = sum(r["timed_out"] in ("1", "True") for r in rows)
    return len(rows), collided / max(len(rows), 1), timeouts, sum(passed) / max(len(passed), 1)


def compare(a: Path, b: Path) -> list[str]:
    lines = []
    for fa in sorted(a.rglob("episodes.csv")):
        rel = fa.relative_to(a)
        if not (b / rel).exists():
            lines.append(f"{rel}: not in {b}")
            continue
        ra, rb = _rows(fa), _rows(b / rel)
        same = [k for k in ra if k in rb and all(ra[k][c] == rb[k].get(c) for c in ra[k] if c not in TIMING)]
        moved = [k for k in ra if k in rb and any(ra[k][c] != rb[k][c] for c in OUTCOME)]
        (n, cr_a, to_a, pt_a), (_, cr_b, to_b, pt_b) = _pooled(ra.values()), _pooled(rb.values())
        se = math.sqrt(max(cr_a * (1 - cr_a), 1e-12) / max(n, 1))
        lines.append(f"{rel}: {len(same)} of {len(ra)} rows identical; CR {cr_a:.3f} -> {cr_b:.3f} (SE {se:.3f}), "
                     f"timeouts {to_a} -> {to_b}, PT {pt_a:.3f} -> {pt_b:.3f} s; outcome or steps moved: "
                     + (", ".join(f"{m} {e}" for m, e in moved) or "none"))  # fmt: skip
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args()
    print("\n".join(compare(args.a, args.b)))


if __name__ == "__main__":
    main()
