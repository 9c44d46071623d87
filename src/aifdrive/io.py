"""Files that are never half-written, and the record every result carries of how it was made.

Every writer goes through ``atomic_write``: the content goes to a temporary file in the target's folder,
is flushed to disk, and is renamed onto the target (``os.replace``), so a reader (or a run killed
mid-write) sees the old file or the new one, never a part. A writer killed before the rename leaves its
temporary file (``.NAME.tmp*``); the next owner of the folder removes it (``remove_temporaries``).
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
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}{TEMP_MARK}", suffix=suffix)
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
    _fsync_dir(path.parent)  # the rename itself survives a power cut (a kill needs no fsync)
    return path


TEMP_MARK = ".tmp"  # atomic_write's temporary files: ".NAME.tmp<random>[suffix]"


def is_temporary(name: str) -> bool:
    """Whether a file name is one of ``atomic_write``'s temporary files."""
    return name.startswith(".") and TEMP_MARK in name[1:]


def remove_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files that killed writers left in ``folder`` (not in its subfolders); the
    removed paths. Only for the folder's owner: another writer's file in flight would go too."""
    folder = Path(folder)
    gone = [p for p in (folder.iterdir() if folder.is_dir() else ()) if p.is_file() and is_temporary(p.name)]
    for p in gone:
        p.unlink(missing_ok=True)
    return gone


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems cannot sync a directory
        pass
    finally:
        os.close(fd)


def check_out_dir(path: str | os.PathLike) -> Path:
    """``path`` as a Path, or a ValueError when it names a file: a command writes a folder there."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"out must be a directory; {path} is a file")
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
