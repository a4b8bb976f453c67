"""The temporary file an atomic write fills before ``os.replace`` puts it in place.

``tempfile.mkstemp`` creates its file with mode 0600 whatever the umask, and ``os.replace``
keeps that mode: every JSON record and identified model written through it was readable by its
owner only, where the CSV files and figures beside them had the usual 0644. The file here is
created like ``open(path, "w")`` creates one, mode 0666 less the umask, under a random name in
the target's folder (the same file system, so the replace is atomic).
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

__all__ = ["temp_beside"]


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
