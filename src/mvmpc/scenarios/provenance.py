"""What produced a run: versions, git commit, platform, time, configuration, seeds and the model
file's hash, so that a result can be repeated exactly; and an atomic JSON writer for files that
are rewritten while a long run progresses (a reader never sees half a file).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
from collections.abc import Mapping
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

from mvmpc.atomic_files import write_bytes_atomic

__all__ = ["file_sha256", "git_commit", "jsonable", "package_versions", "provenance",
           "write_json_atomic", "write_text_atomic"]

#: Distributions whose versions are recorded (import name -> distribution name).
_PACKAGES: dict[str, str] = {
    "numpy": "numpy", "scipy": "scipy", "pandas": "pandas", "pandapower": "pandapower",
    "numba": "numba", "daqp": "daqp", "plotly": "plotly", "pydantic": "pydantic",
}


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON values: dataclasses and mappings become dicts, tuples and sets lists,
    numpy scalars and arrays Python values, paths strings, non-finite floats None; anything else
    unknown becomes its ``str``.

    Parameters
    ----------
    obj : object
        The value to convert.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | set | frozenset):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "tolist") and callable(obj.tolist):  # numpy arrays and scalars
        return jsonable(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    return str(obj)


def file_sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes.

    Parameters
    ----------
    path : str or path-like
        The file.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def git_commit(path: str | os.PathLike | None = None) -> str | None:
    """``git rev-parse HEAD`` in the repository holding ``path`` (default: this package), or None
    when git or the repository is not available.

    Parameters
    ----------
    path : str or path-like, optional
        A file or folder in the repository; default this package.
    """
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True,
                             text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    out = res.stdout.strip()
    return out if res.returncode == 0 and out else None


def _git_dirty(path: Path) -> bool | None:
    try:
        res = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=path,
                             capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(res.stdout.strip()) if res.returncode == 0 else None


def package_versions() -> dict[str, str | None]:
    """Versions of mvmpc, Python and the numerical packages (None if one is not installed)."""
    from mvmpc import __version__

    out: dict[str, str | None] = {"mvmpc": __version__, "python": platform.python_version()}
    for mod, dist in _PACKAGES.items():
        try:
            out[mod] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            m = sys.modules.get(mod)
            out[mod] = getattr(m, "__version__", None) if m is not None else None
    return out


def provenance(config: Mapping[str, Any], *, model_path: str | os.PathLike | None = None,
               seed: Any = None) -> dict[str, Any]:
    """What produced a run, as a JSON-ready dict.

    Parameters
    ----------
    config : mapping
        The run's configuration (plan, controller settings, ...); stored via :func:`jsonable`.
    model_path : path, optional
        The model file used; its sha256 and size are recorded.
    seed : int, sequence or mapping, optional
        The random seed(s) (e.g. ``{"seed": 1, "validation_seed": 2}``).

    Returns
    -------
    dict
        ``versions``, ``git_commit``, ``git_dirty``, ``platform``, ``created_utc``, ``argv``,
        ``config``, ``seed``, ``model`` (``path``, ``sha256``, ``bytes``; None without a model).
    """
    pkg = Path(__file__).resolve().parent
    model = None
    if model_path is not None:
        p = Path(model_path)
        model = {"path": str(p), "sha256": file_sha256(p), "bytes": p.stat().st_size}
    commit = git_commit(pkg)
    return {
        "versions": package_versions(),
        "git_commit": commit,
        "git_dirty": _git_dirty(pkg) if commit is not None else None,
        "platform": {"system": platform.system(), "release": platform.release(),
                     "machine": platform.machine(), "platform": platform.platform(),
                     "python_implementation": platform.python_implementation()},
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "argv": list(sys.argv),
        "config": jsonable(config),
        "seed": jsonable(seed),
        "model": model,
    }


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (:func:`write_bytes_atomic`).

    Parameters
    ----------
    path : str or path-like
        The file.
    text : str
        The content.
    """
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` (through :func:`jsonable`) as indented JSON to ``path`` atomically.

    Parameters
    ----------
    path : str or path-like
        The file.
    obj : object
        The value (through :func:`jsonable`).
    """
    return write_text_atomic(path, json.dumps(jsonable(obj), indent=2) + "\n")
