"""Kill anywhere, lose nothing: ``aifdrive evaluate`` / ``ablate`` / ``reproduce`` / ``frontier`` /
``robustness`` killed with SIGKILL at a random moment and started again with the same arguments end with
the files of an uninterrupted run, no temporary or lock file left, and no process of the killed run alive.

Each command runs in a subprocess (``python -m aifdrive.cli``) carrying a marker in its environment, which
its workers and multiprocessing's helpers inherit: a process is "of the killed run" when its environment
holds the marker (read from /proc, so Linux only).

Files are compared byte for byte except what says how a run went rather than what it found
(``VOLATILE_*``): the per-episode planning time, the manifests' execution timings and counts and their
creation time, and the wall-time lines of REPRODUCTION.md. The output folder's own path (in the recorded
command line) is replaced by a placeholder.
"""

import csv
import io
import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

import aifdrive
from aifdrive import io as aio
from aifdrive.evaluation import store

pytestmark = pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="reads processes from /proc")

SRC = str(Path(aifdrive.__file__).resolve().parents[1])
VOLATILE_COLUMNS = ("mean_plan_ms",)  # batch files, episodes.csv: wall time per step
# manifest.json "execution": when and how fast each call ran, how many processes it used (fewer on a
# resume with fewer batches left), and the account of batches a kill cut short
VOLATILE_EXECUTION = ("created", "wall_s", "episodes_run", "episodes_per_s", "batch_compute_s",
                      "batch_episode_slots", "compile_s", "xla", "workers")  # fmt: skip
VOLATILE_TOP = ("created", "totals")  # reproduce's and the sweeps' own manifest.json
VOLATILE_LINES = ("- wall time", "- batch compute", "- estimated wall time")  # REPRODUCTION.md

TINY_AIF = ["--set", "n_particles=8", "--set", "n_policies=8", "--set", "n_elites=2", "-p", "max_steps=30"]
EVALUATE = ["evaluate", "--agent", "reactive", "--modes", "hesitant,sudden_stop", "--batch-size", "1", "--no-progress"]
ABLATE = ["ablate", "--modes", "sudden_stop", "--episodes-per-mode", "1", "--batch-size", "1", "--no-progress",
          *TINY_AIF]  # fmt: skip
REPRODUCE = ["reproduce", "--agents", "reactive", "--episodes-per-mode", "1", "--batch-size", "1", "--no-progress",
             *TINY_AIF]  # fmt: skip
SWEEP = ["--modes", "hesitant,sudden_stop", "--episodes-per-mode", "2", "--batch-size", "1", "--no-progress"]
FRONTIER = ["frontier", "--agents", "reactive,ppo_lstm", *SWEEP]
ROBUSTNESS = ["robustness", "--agents", "reactive", "--faults", "miss", *SWEEP]


# ---- processes ----------------------------------------------------------------------------------


def start(args, out, marker):
    """The command in a subprocess, its stderr in a file beside ``out``."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([SRC, os.environ.get("PYTHONPATH", "")]),
           "MPLBACKEND": "Agg", "AIFDRIVE_KILL_TEST": marker}  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.parent / f"stderr-{marker}.txt", "wb") as err:
        return subprocess.Popen([sys.executable, "-m", "aifdrive.cli", *args, "--out", str(out)], env=env,
                                stdout=subprocess.DEVNULL, stderr=err)  # fmt: skip


def finished(p, out, marker):
    assert p.returncode == 0, (out.parent / f"stderr-{marker}.txt").read_text()[-3000:]


def marked(marker) -> list[int]:
    """Live processes (zombies have no environment) whose environment holds ``marker``."""
    needle = f"AIFDRIVE_KILL_TEST={marker}".encode()
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if needle in (p / "environ").read_bytes().split(b"\0"):
                    out.append(int(p.name))
            except OSError:  # gone, or not ours
                pass
    return out


def wait_none_marked(marker, timeout_s) -> list[int]:
    """The marked processes still alive after ``timeout_s`` (polling)."""
    t_end = time.monotonic() + timeout_s
    while (left := marked(marker)) and time.monotonic() < t_end:
        time.sleep(0.1)
    return left


def run_to_end(args, out, timeout_s=900) -> float:
    """Run a command uninterrupted; its wall seconds."""
    marker = uuid.uuid4().hex
    t0 = time.monotonic()
    p = start(args, out, marker)
    p.wait(timeout=timeout_s)
    finished(p, out, marker)
    return time.monotonic() - t0


def kill_and_resume(args, out, delay_s, timeout_s=900) -> dict:
    """Start ``args``, SIGKILL it after ``delay_s`` (unless it ended by then), check that none of its
    processes outlives it, then rerun the same command to its end. What happened, as a dict."""
    marker = uuid.uuid4().hex
    p = start(args, out, marker)
    try:
        p.wait(timeout=delay_s)
    except subprocess.TimeoutExpired:
        children = [pid for pid in marked(marker) if pid != p.pid]
        p.send_signal(signal.SIGKILL)
        p.wait()
        orphans = wait_none_marked(marker, timeout_s=15.0)  # a worker still starting (imports) ends at its setup
        assert not orphans, f"processes of the killed run still alive: {orphans}"
        left = [f.name for f in out.rglob("*") if f.is_file()] if out.exists() else []
        run_to_end(args, out, timeout_s)
        return {"killed": True, "children_at_kill": len(children), "restarts": 1,
                "left": f"{sum(n.endswith('.csv') and not n.startswith('.') for n in left)} csv, "
                        f"{sum(aio.is_temporary(n) for n in left)} temporary, {left.count('.lock')} .lock"}  # fmt: skip
    finished(p, out, marker)
    return {"killed": False, "children_at_kill": 0, "restarts": 0, "left": "-"}


# ---- files ---------------------------------------------------------------------------------------


def mask_csv(text):
    rows = list(csv.reader(io.StringIO(text)))
    cols = [i for i, c in enumerate(rows[0]) if c in VOLATILE_COLUMNS]
    for r in rows[1:]:
        for i in cols:
            r[i] = "*"
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


def mask_manifest(text):
    doc = json.loads(text)
    for k in VOLATILE_TOP if "execution" not in doc else ():
        doc.pop(k, None)
    for k in VOLATILE_EXECUTION:
        doc.get("execution", {}).pop(k, None)
    return json.dumps(doc, indent=1, sort_keys=True)


def mask_reproduction(text):
    out = []
    for line in text.split("\n"):
        if line.startswith(VOLATILE_LINES):
            line = re.sub(r"\d+(\.\d+)?", "#", line)
        elif re.match(r"\| (ablation|baseline)/", line):  # runs table: the last two cells are wall s, episodes/s
            cells = line.split(" | ")
            line = " | ".join([*cells[:-2], "#", "# |"])
        out.append(line)
    return "\n".join(out)


def contents(root: Path) -> dict:
    """{relative path: content with the volatile fields masked} of every file under ``root``; fails on a
    temporary or lock file."""
    files = sorted(p for p in root.rglob("*") if p.is_file())
    left = [str(p.relative_to(root)) for p in files if aio.is_temporary(p.name) or p.name == ".lock"]
    assert not left, f"left behind in {root}: {left}"
    out = {}
    for p in files:
        if p.suffix == ".png":  # a sweep's figure, drawn from its tables: the same bytes
            out[str(p.relative_to(root))] = p.read_bytes()
            continue
        text = p.read_text(encoding="utf-8").replace(str(root), "<out>")
        if p.suffix == ".csv":
            text = mask_csv(text)
        elif p.name == "manifest.json":
            text = mask_manifest(text)
        elif p.name == "REPRODUCTION.md":
            text = mask_reproduction(text)
        out[str(p.relative_to(root))] = text
    return out


def assert_same(trial: Path, ref: Path):
    a, b = contents(trial), contents(ref)
    assert sorted(a) == sorted(b)
    for k in b:
        assert a[k] == b[k], f"{k} differs from the uninterrupted run"


# ---- the uninterrupted runs, once per session ----------------------------------------------------


@pytest.fixture(scope="session")
def reference(tmp_path_factory):
    """``reference(args, warm)``: (folder, wall seconds) of an uninterrupted run of ``args``, made once.
    ``warm``: a second run too (compiled code then comes from JAX's persistent cache, as in the trials),
    whose files must equal the first's; the seconds are the faster run's."""
    made = {}

    def get(args, warm=False):
        key = tuple(args)
        if key not in made:
            out = tmp_path_factory.mktemp("reference") / "out"
            wall_s = run_to_end(args, out)
            if warm:
                again = tmp_path_factory.mktemp("reference") / "out"
                wall_s = min(wall_s, run_to_end(args, again))  # the faster: the other may have met a busy machine
                assert_same(again, out)
            made[key] = (out, wall_s)
        return made[key]

    return get


# ---- tests ---------------------------------------------------------------------------------------


def test_workers_end_with_a_killed_parent():
    """A worker busy in a task (a minute's sleep) ends within seconds of its parent's SIGKILL."""
    marker = uuid.uuid4().hex
    code = ("import time\nfrom aifdrive.evaluation import executor\n"
            "ex = executor.make_executor('local', workers=2)\n"
            "list(ex.map_unordered(time.sleep, [60, 60]))\n")  # fmt: skip
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([SRC, os.environ.get("PYTHONPATH", "")]),
           "AIFDRIVE_KILL_TEST": marker}  # fmt: skip
    p = subprocess.Popen([sys.executable, "-c", code], env=env)
    try:
        t_end = time.monotonic() + 60
        while len([q for q in marked(marker) if q != p.pid]) < 2 and time.monotonic() < t_end:
            time.sleep(0.2)
        workers = [q for q in marked(marker) if q != p.pid]
        assert len(workers) >= 2, "the pool's workers did not start"
        time.sleep(3.0)  # past their initializer, into the sleep
    finally:
        p.kill()
        p.wait()
    assert not wait_none_marked(marker, timeout_s=5.0)


def test_a_lock_whose_holder_is_gone_is_taken(tmp_path):
    """The lock is an flock: what the file says (a killed run's pid, reused since or not; nothing, when
    the kill came between creating and writing it) does not keep a restart out; a holder does."""
    for text in (f"{socket.gethostname()} 1", f"{socket.gethostname()} {2**22 + 4321}", ""):
        (tmp_path / ".lock").write_text(text)
        with store.FolderLock(tmp_path):
            assert (tmp_path / ".lock").read_text() == f"{socket.gethostname()} {os.getpid()}"
            with pytest.raises(store.RunMismatch, match="being written by another run"):
                store.FolderLock(tmp_path).__enter__()
        assert not (tmp_path / ".lock").exists()


def test_a_killed_evaluate_resumes_to_the_same_files(reference, tmp_path):
    args = [*EVALUATE, "--episodes-per-mode", "3", "--workers", "1"]
    ref, wall_s = reference(args)
    delay_s = random.Random(0).uniform(0, wall_s)
    kill_and_resume(args, tmp_path / "out", delay_s)
    assert_same(tmp_path / "out", ref)


def kill_trials(reference, tmp_path, trials, seed: int) -> None:
    """Each of ``trials`` (argument lists) killed at a seeded random moment of its uninterrupted run's
    wall time and resumed; a run that ended before its kill is checked too, then tried again (3 tries).
    Every trial must end with the reference's files. The trials are printed (pytest -s)."""
    rng = random.Random(seed)
    report = []
    for i, args in enumerate(trials):
        ref, wall_s = reference(args, warm=True)
        for attempt in range(3):
            delay_s = rng.uniform(0, wall_s)
            out = tmp_path / f"trial{i}-{attempt}"
            got = kill_and_resume(args, out, delay_s)
            assert_same(out, ref)
            report.append(f"{args[0]:10s} kill at {delay_s:5.1f} s of {wall_s:5.1f} s: killed {got['killed']}, "
                          f"{got['children_at_kill']} child processes, left {got['left']}; "
                          f"{got['restarts']} restart(s), identical")  # fmt: skip
            if got["killed"]:
                break
    print("\n" + "\n".join(report))


@pytest.mark.slow
def test_kills_at_random_moments_of_evaluate_ablate_reproduce(reference, tmp_path):
    """Seven kill points (seeded)."""
    trials = [[*EVALUATE, "--episodes-per-mode", "20", "--workers", "2"]] * 3
    trials += [[*ABLATE, "--workers", "2"]] * 2 + [[*REPRODUCE, "--workers", "1"]] * 2
    kill_trials(reference, tmp_path, trials, seed=20261215)


@pytest.mark.slow
def test_kills_at_random_moments_of_frontier_and_robustness(reference, tmp_path):
    """The two sweeps of evaluate runs, one kill point each (seeded)."""
    kill_trials(reference, tmp_path, [[*FRONTIER, "--workers", "2"], [*ROBUSTNESS, "--workers", "2"]], seed=20261216)
