"""Identified models and OPF references kept on disk between processes, keyed by content.

A study's set-up — the impulse-response identification (its step experiments and held-out
validation on the RMS plant) and the OPF references per hour — is a deterministic function of
the net's content, the control set-up, the settings and mvmpc's own code. Inside one process
:func:`mvmpc.identification.run.identify_on_net` and :func:`mvmpc.control.opf.opf_references`
already keep their results by content; a :class:`ResultStore` keeps them on disk, so that a
later ``mvmpc reproduce`` or ``mvmpc compare`` (a new process) starts from them instead of
computing them again. The results are the same objects, so the study's output is the same.

What a key holds (:meth:`ResultStore.key`): the kind of result, the caller's parts (the net's
:func:`~mvmpc.network.content.net_fingerprint`, the ``repr`` of the set-up and settings) and
:func:`code_fingerprint` — the sha256 of every file of the installed mvmpc package (code and
data) with the versions of Python and of the numerical packages. Any change to mvmpc's code,
data or those packages gives new keys: an entry is never used by code other than the code that
computed it. Entries are not removed by the studies: :meth:`ResultStore.prune` (``mvmpc cache
--prune``) removes those of other code, and the folder can be deleted at any time.

Safe fallbacks, never silent garbage: an entry that cannot be read (truncated, written by
another pickle protocol, its classes changed) is reported with a :class:`ResultStoreWarning` and
computed again (and overwritten); a folder that cannot be written is reported the same way and
the study goes on without storing. Entries are pickles: the folder is the user's own, like
numba's cache, and must not be shared with untrusted users.

The default folder (:func:`default_store_dir`): ``$MVMPC_CACHE_DIR``, else
``$XDG_CACHE_HOME/mvmpc``, else ``~/.cache/mvmpc``. The CLI's ``--no-cache`` turns it off.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import platform
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from mvmpc.atomic_files import write_bytes_atomic
from mvmpc.scenarios.provenance import package_versions
from mvmpc.studies.parallel import record_bytes

__all__ = ["Origins", "ResultStore", "ResultStoreWarning", "StoreKey", "code_fingerprint",
           "default_store_dir", "identification_key", "load_or_compute", "opf_key",
           "stored_identification", "stored_opf", "tree_digest"]

#: Layout version of the folder (a new one starts a new subfolder). 2: an entry file is two
#: pickles, a header (format, key, the code's fingerprint) and the value, so that the header
#: is read without unpickling the value (and importing what it needs).
_FORMAT = 2


class ResultStoreWarning(UserWarning):
    """An entry could not be read, or the folder not written: the result is computed here."""


def default_store_dir() -> Path:
    """``$MVMPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/mvmpc``, else ``~/.cache/mvmpc``."""
    env = os.environ.get("MVMPC_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "mvmpc"


@lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """sha256 (hex) of the mvmpc package's files (:func:`tree_digest` of its folder), of
    :func:`~mvmpc.scenarios.provenance.package_versions` and of the Python implementation: what
    a stored result was computed with. Once per process (the package's files do not change
    under a running process)."""
    h = hashlib.sha256(tree_digest(Path(__file__).resolve().parent.parent).encode())
    h.update(repr(sorted(package_versions().items())).encode())
    h.update(platform.python_implementation().encode())
    return h.hexdigest()


def tree_digest(root: Path) -> str:
    """sha256 (hex) of every file under ``root``: relative path and bytes, in sorted order;
    compiled caches (``__pycache__``, ``*.pyc``) left out.

    Parameters
    ----------
    root : Path
        A folder.
    """
    h = hashlib.sha256()
    files = sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())
    for p in files:
        if "__pycache__" in p.parts or p.suffix == ".pyc":
            continue
        rel = p.as_posix().encode()
        data = (root / p).read_bytes()
        h.update(len(rel).to_bytes(4, "little") + rel + len(data).to_bytes(8, "little") + data)
    return h.hexdigest()


@dataclass(frozen=True)
class StoreKey:
    """One entry's address (made by :meth:`ResultStore.key`).

    Parameters
    ----------
    kind : str
        What the result is; the entry's folder.
    digest : str
        sha256 (hex) of the kind, the caller's parts and :func:`code_fingerprint`.
    """

    kind: str
    digest: str


class ResultStore:
    """A folder of results keyed by content (see the module doc).

    Parameters
    ----------
    root : path
        The folder (created when the first entry is written).
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self._warned_write = False

    def __repr__(self) -> str:
        return f"ResultStore({str(self.root)!r})"

    def key(self, kind: str, *parts: str) -> StoreKey:
        """The key of a result of ``kind`` computed from inputs described by ``parts``.

        Parameters
        ----------
        kind : str
            What the result is (``"identification"``, ``"opf"``); letters, digits, ``_``, ``-``.
        *parts : str
            The inputs' content: fingerprints and ``repr`` of settings. Two calls that differ
            in any input must differ in a part.
        """
        if not kind or not all(c.isalnum() or c in "_-" for c in kind):
            raise ValueError(f"ResultStore.key: kind must be letters, digits, _ or -, got {kind!r}")
        h = hashlib.sha256()
        for part in (kind, code_fingerprint(), *parts):
            if not isinstance(part, str):
                raise TypeError(f"ResultStore.key: parts must be str, got {type(part).__name__}")
            b = part.encode()
            h.update(len(b).to_bytes(8, "little") + b)
        return StoreKey(kind, h.hexdigest())

    def path(self, key: StoreKey) -> Path:
        """The entry's file.

        Parameters
        ----------
        key : StoreKey
            From :meth:`key`.
        """
        return self.root / f"v{_FORMAT}" / key.kind / key.digest[:2] / f"{key.digest}.pkl"

    def load(self, key: StoreKey, expected: type | tuple[type, ...] = object) -> Any | None:
        """The stored result, or None when there is none; an entry that cannot be read, or
        whose value is not an instance of ``expected``, gives a :class:`ResultStoreWarning`
        and None (the caller computes it again).

        Parameters
        ----------
        key : StoreKey
            From :meth:`key`.
        expected : type or tuple of types
            What the value must be.
        """
        path = self.path(key)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as exc:
            warnings.warn(f"result store: cannot read {path} ({exc}); computing it again",
                          ResultStoreWarning, stacklevel=2)
            return None
        try:
            f = io.BytesIO(data)
            header = pickle.load(f)
            if not (isinstance(header, dict) and header.get("format") == _FORMAT
                    and header.get("key") == key):
                raise ValueError("not an entry of this key")
            value = pickle.load(f)
            if not isinstance(value, expected):
                raise TypeError(f"a {type(value).__name__}, not the result expected")
            return value
        except Exception as exc:  # truncated, foreign or stale file: computed again
            warnings.warn(f"result store: unreadable entry {path} ({type(exc).__name__}: "
                          f"{exc}); computing it again", ResultStoreWarning, stacklevel=2)
            return None

    def entries(self) -> dict[str, tuple[int, int]]:
        """Per kind, the number of entries and their size (bytes), of this layout only."""
        out: dict[str, tuple[int, int]] = {}
        for path in self._entry_files():
            n, size = out.get(path.parent.parent.name, (0, 0))
            out[path.parent.parent.name] = (n + 1, size + path.stat().st_size)
        return dict(sorted(out.items()))

    def clear(self) -> int:
        """Remove every entry (only files of this layout, ``v<N>/<kind>/<xx>/<sha256>.pkl``,
        and the folders they leave empty: a ``--cache-dir`` pointed at a folder holding other
        files loses none of them). Returns the number of entries removed."""
        return self._remove(self._entry_files())

    def stale_entries(self) -> list[Path]:
        """The entries no run of this code can use: written by another version of mvmpc's code
        or of the numerical packages (:func:`code_fingerprint`), in another layout, or
        unreadable. Only each entry's header is read.
        """
        here = code_fingerprint()
        stale = []
        for path in self._entry_files():
            current = False
            if path.parent.parent.parent.name == f"v{_FORMAT}":  # another layout: stale unread
                try:
                    with path.open("rb") as f:  # the header only, not the value
                        header = pickle.load(f)
                    current = isinstance(header, dict) and header.get("code") == here
                except Exception:  # unreadable: a run would compute it again anyway
                    pass
            if not current:
                stale.append(path)
        return stale

    def prune(self) -> int:
        """Remove :meth:`stale_entries` (and the folders they leave empty); the entries of this
        code stay. Returns the number of entries removed."""
        return self._remove(self.stale_entries())

    def _remove(self, paths: list[Path]) -> int:
        for path in paths:
            path.unlink(missing_ok=True)  # another process may have removed it meanwhile
        for d in sorted((p for p in self.root.glob("v*/*/*") if p.is_dir()), reverse=True):
            for parent in (d, d.parent, d.parent.parent):
                try:
                    parent.rmdir()  # only when empty
                except OSError:
                    break
        return len(paths)

    def _entry_files(self) -> list[Path]:
        return sorted(p for p in self.root.glob("v*/*/*/*.pkl")
                      if p.is_file() and p.parent.name == p.stem[:2]
                      and len(p.stem) == 64 and all(c in "0123456789abcdef" for c in p.stem))

    def save(self, key: StoreKey, value: Any) -> bool:
        """Store ``value`` under ``key`` (atomically: a reader sees the old entry or the new
        one). Returns False, with a :class:`ResultStoreWarning` the first time, when the folder
        cannot be written; the caller goes on without it.

        Parameters
        ----------
        key : StoreKey
            From :meth:`key`.
        value : object
            The result (picklable, read-only mappings included).
        """
        data = (record_bytes({"format": _FORMAT, "key": key, "code": code_fingerprint()})
                + record_bytes(value))
        try:
            write_bytes_atomic(self.path(key), data)
        except OSError as exc:
            if not self._warned_write:
                warnings.warn(f"result store: cannot write under {self.root} ({exc}); going on "
                              "without storing", ResultStoreWarning, stacklevel=2)
                self._warned_write = True
            return False
        return True


class Origins:
    """Where a study's identifications and OPFs came from, as its output files record it
    (``result_store`` in ``summary.json``, ``compare.json``'s provenance, ``day.json``): the
    store's ``dir`` and, per ``identification <kind> <label>`` and ``OPF <kind> <label>``,
    ``"loaded"`` or ``"computed"`` (the first record of a name stands).

    Parameters
    ----------
    store : ResultStore or None
        None: nothing is recorded (:meth:`record` is None).
    """

    def __init__(self, store: ResultStore | None) -> None:
        self._store = store
        self._items: dict[str, str] = {}

    def add(self, what: str, kind: str, label: str, loaded: bool) -> None:
        """One result: ``what`` (``"identification"`` or ``"OPF"``) with ``kind`` inputs or
        references (``pf``, ``q``) at operating point ``label``.

        Parameters
        ----------
        what : {"identification", "OPF"}
        kind : str
        label : str
        loaded : bool
            Taken from the store (else computed).
        """
        self._items.setdefault(f"{what} {kind} {label}", "loaded" if loaded else "computed")

    def record(self) -> dict[str, str] | None:
        """The JSON-ready record; None without a store."""
        return None if self._store is None else {"dir": str(self._store.root), **self._items}

    def identification(self, net: Any, label: str, *, setup: Any, input_kind: str = "pf",
                       use_store: bool = True) -> tuple[Any, bool]:
        """:func:`stored_identification` through this record's store, recorded; ``(result,
        loaded)``.

        Parameters
        ----------
        net : pandapowerNet
        label : str
            The model's operating point.
        setup : ControlSetup
        input_kind : {"pf", "q"}
        use_store : bool
            False: identified anew, the store neither read nor written (recorded computed).
        """
        res, loaded = stored_identification(self._store if use_store else None, net, label,
                                            setup=setup, input_kind=input_kind)
        self.add("identification", input_kind, label, loaded)
        return res, loaded

    def opf(self, net: Any, setup: Any, kind: str, label: str, config: Any = None,
            ) -> tuple[Any, bool]:
        """:func:`stored_opf` through this record's store, recorded as ``OPF <kind> <label>``;
        ``(result, loaded)``.

        Parameters
        ----------
        net : pandapowerNet
        setup : ControlSetup
        kind : str
            ``pf`` or ``q`` references.
        label : str
            The operating point.
        config : OPFConfig, optional
        """
        res, loaded = stored_opf(self._store, net, setup, config)
        self.add("OPF", kind, label, loaded)
        return res, loaded


def load_or_compute(store: ResultStore | None, key: StoreKey | None, expected: type,
                    compute: Callable[[], Any]) -> tuple[Any, bool]:
    """``(value, loaded)``: the stored value of ``key``, else ``compute()`` (then stored).

    Parameters
    ----------
    store : ResultStore or None
        None (or ``key`` None): just ``compute()``.
    key : StoreKey or None
        From :meth:`ResultStore.key`.
    expected : type
        What the value is (:meth:`ResultStore.load`).
    compute : callable
        Computes the value when the store has none.
    """
    if store is None or key is None:
        return compute(), False
    value = store.load(key, expected)
    if value is not None:
        return value, True
    value = compute()
    store.save(key, value)
    return value, False


def identification_key(store: ResultStore, net: Any, operating_point: str, *, method: str,
                       setup: Any, input_kind: str, validate: bool) -> StoreKey:
    """The key of :func:`~mvmpc.identification.run.identify_on_net` on ``net`` with these
    arguments and the default plant and identification settings (which follow from ``setup``,
    the net and the code).

    Parameters
    ----------
    store : ResultStore
    net : pandapowerNet
        Its content (:func:`~mvmpc.network.content.net_fingerprint`) is part of the key.
    operating_point : str
    method : str
    setup : ControlSetup
    input_kind : str
    validate : bool
        As in :func:`~mvmpc.identification.run.identify_on_net`.
    """
    from mvmpc.network.content import net_fingerprint

    return store.key("identification", net_fingerprint(net), operating_point, method,
                     repr(setup), input_kind, repr(bool(validate)))


def opf_key(store: ResultStore, net: Any, setup: Any, config: Any) -> StoreKey:
    """The key of :func:`~mvmpc.control.opf.opf_references` ``(net, setup, config)``.

    Parameters
    ----------
    store : ResultStore
    net : pandapowerNet
        Its content is part of the key.
    setup : ControlSetup
    config : OPFConfig or None
        None: the default configuration (keyed as ``OPFConfig()``).
    """
    from mvmpc.control.opf import OPFConfig
    from mvmpc.network.content import net_fingerprint

    return store.key("opf", net_fingerprint(net), repr(setup),
                     repr(OPFConfig() if config is None else config))


def stored_identification(store: ResultStore | None, net: Any, operating_point: str, *,
                          setup: Any, input_kind: str = "pf") -> tuple[Any, bool]:
    """``(result, loaded)``: :func:`~mvmpc.identification.run.identify_on_net` (step method,
    no held-out validation) of ``net`` through ``store`` (None: just identified).

    Parameters
    ----------
    store : ResultStore or None
    net : pandapowerNet
    operating_point : str
        The model's label.
    setup : ControlSetup
    input_kind : {"pf", "q"}
    """
    from mvmpc.identification.run import IdentifyResult, identify_on_net

    key = None if store is None else identification_key(
        store, net, operating_point, method="step", setup=setup, input_kind=input_kind,
        validate=False)
    return load_or_compute(store, key, IdentifyResult, lambda: identify_on_net(
        net, operating_point, method="step", setup=setup, validate=False,
        input_kind=input_kind))  # type: ignore[arg-type]


def stored_opf(store: ResultStore | None, net: Any, setup: Any, config: Any = None,
               ) -> tuple[Any, bool]:
    """``(result, loaded)``: :func:`~mvmpc.control.opf.opf_references` ``(net, setup, config)``
    through ``store`` (None: just solved).

    Parameters
    ----------
    store : ResultStore or None
    net : pandapowerNet
    setup : ControlSetup
    config : OPFConfig, optional
    """
    from mvmpc.control.opf import OPFResult, opf_references

    key = None if store is None else opf_key(store, net, setup, config)
    return load_or_compute(store, key, OPFResult, lambda: opf_references(net, setup, config))
