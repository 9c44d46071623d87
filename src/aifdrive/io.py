"""Files that are never half-written, and the record every result carries of how it was made.

Every writer goes through ``atomic_write``: the content goes to a temporary file in the target's folder,
is flushed to disk, and is renamed onto the target (``os.replace``), so a reader (or a run killed
mid-write) sees the old file or the new one, never a part.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import warnings
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

# what a result depends on; a package that is not installed is recorded as None
VERSIONED_PACKAGES = ("aifdrive", "jax", "jaxlib", "numpy", "gymnasium", "matplotlib", "imageio",
                      "torch", "stable_baselines3", "sb3_contrib")  # fmt: skip


def atomic_write(path: str | os.PathLike, write: Callable[[str], Any], suffix: str = "") -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it onto ``path``.
    ``suffix`` keeps the extension for writers that add or check one (``np.savez``, ``savefig``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix or ".tmp")
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would make shipped files unreadable to others
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically."""

    def write(tmp):
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)

    return atomic_write(path, write)


def to_jsonable(v: Any):
    """Plain JSON values of a config: NumPy/JAX arrays to lists, inf/nan to strings, paths to str."""
    if isinstance(v, Mapping):
        return {str(k): to_jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [to_jsonable(x) for x in v]
    if isinstance(v, (np.ndarray, np.generic)) or hasattr(v, "__array__"):
        a = np.asarray(v)
        return to_jsonable(a.tolist()) if a.ndim else to_jsonable(a.item())
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)  # JSON has no inf / nan
    if isinstance(v, Path):
        return str(v)
    return v


def write_json(path: str | os.PathLike, obj: Mapping[str, Any], indent: int = 2) -> Path:
    """Write a dict (NumPy / JAX values allowed) as indented JSON, atomically."""
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=indent) + "\n")


def package_versions() -> dict[str, str | None]:
    """Versions of Python and of the packages a result depends on (None where not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_revision(cwd: str | os.PathLike | None = None) -> str | None:
    """The source tree's commit (with '-dirty' when it has uncommitted changes), or None outside git."""
    cwd = Path(cwd) if cwd is not None else Path(__file__).resolve().parent

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=5, check=True).stdout.strip()

    try:
        with warnings.catch_warnings():  # git is a fork+exec child: JAX's fork warning does not apply
            warnings.simplefilter("ignore", RuntimeWarning)
            rev = git("rev-parse", "HEAD")
            dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    return f"{rev}-dirty" if dirty else rev


def run_metadata() -> dict[str, Any]:
    """What every config or manifest records besides its own settings: versions, revision, command line."""
    return {
        "versions": package_versions(),
        "git_revision": git_revision(),
        "command": [Path(sys.argv[0]).name, *sys.argv[1:]],
        "platform": platform.platform(),
    }
