"""Atomic file writes: a temporary file beside the target, filled, then ``os.replace``.

Every writer of a result file goes through :func:`write_atomic` (or :func:`write_bytes_atomic`):
a reader, or a study interrupted mid-write, sees the old content or the new one, never half a
file. The temporary file (:func:`temp_beside`) is created like ``open(path, "w")`` creates one,
mode 0666 less the umask (``tempfile.mkstemp``'s 0600 would survive ``os.replace``: every JSON
record and identified model was once readable by its owner only, beside 0644 CSVs and figures),
under a random name in the target's folder (the same file system, so the replace is atomic, and
two writers of one file, threads or processes, never share a temporary file).
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Callable
from pathlib import Path

__all__ = ["temp_beside", "write_atomic", "write_bytes_atomic"]


def temp_beside(path: str | os.PathLike[str]) -> tuple[int, Path]:
    """A new, empty temporary file beside ``path``, open for writing.

    Parameters
    ----------
    path : str or path-like
        The file the temporary one will replace; its folder must exist.

    Returns
    -------
    (int, Path)
        The file descriptor (the caller closes it) and the temporary file's path
        (``.<name>.<random>.tmp``).

    Raises
    ------
    OSError
        If the folder does not exist or cannot be written.
    """
    target = Path(path)
    while True:
        tmp = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:  # 48 random bits taken: draw again
            continue


def write_atomic(path: str | os.PathLike[str], write: Callable[[Path], object], *,
                 durable: bool = False) -> Path:
    """Call ``write(tmp)`` for a temporary file beside ``path`` (:func:`temp_beside`), then
    replace ``path`` with it; the temporary file is removed if anything fails.

    Parameters
    ----------
    path : str or path-like
        The file (replaced atomically); its folder must exist.
    write : callable
        Writes the whole content to the path it is given (which exists, empty).
    durable : bool, default False
        ``fsync`` the content before the replace (survives a power loss, not only an
        interrupted process; costs a disk flush per file).

    Returns
    -------
    Path
        ``path``.
    """
    target = Path(path)
    fd, tmp = temp_beside(target)
    os.close(fd)
    try:
        write(tmp)
        if durable:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` durably and atomically (:func:`write_atomic`), making its
    folder if needed.

    Parameters
    ----------
    path : str or path-like
        The file.
    data : bytes
        The content.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(target, lambda p: p.write_bytes(data), durable=True)
