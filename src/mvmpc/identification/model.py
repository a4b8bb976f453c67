"""The truncated impulse-response model of the paper (Section II.A) and its file format.

The model is

.. math:: y(k) = \\sum_{i=1}^{M} [g_i u(k-i) + \\gamma_i d(k-i)] + \\delta(k)

with, in this package,

* ``y`` the deviations (p.u.) of the controlled bus voltage magnitudes from their values at the
  operating point the model was identified at;
* ``u`` the deviations of the manipulated DGs' power-factor references (dimensionless; absorbing
  convention, pf in (0, 1], so lowering the pf below 1 makes the DG absorb reactive power);
* ``d`` the deviations of the measured disturbances, the active (MW) and reactive (Mvar, positive
  when injected) powers of some DGs;
* ``delta`` the unmeasured rest, not part of the model.

So ``g`` is in p.u. per unit pf and ``gamma`` in p.u./MW or p.u./Mvar. The model is strictly proper:
an input applied at sample ``k`` first shows in ``y(k + 1)``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mvmpc import __version__ as _MVMPC_VERSION
from mvmpc.atomic_files import write_atomic

__all__ = [
    "FILE_FORMAT",
    "FILE_FORMAT_VERSION",
    "METHODS",
    "ImpulseResponseModel",
    "ModelCompatibilityError",
    "ModelFileError",
    "fir_response",
]

FILE_FORMAT = "mvmpc.ImpulseResponseModel"
FILE_FORMAT_VERSION = 1
METHODS = ("step", "fir-ls")

_META_KEYS = (
    "sampling_time_s",
    "output_names",
    "input_names",
    "disturbance_names",
    "operating_point",
    "network",
    "method",
    "plant_version",
    "mvmpc_version",
    "created",
    "info",
)


class ModelFileError(ValueError):
    """A model file is missing, unreadable, corrupt or lacks a field; the message names the file."""


class ModelCompatibilityError(ValueError):
    """A model is used with signals, a sampling time or a network it was not identified for."""


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def fir_response(coeffs: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Output of a strictly proper FIR filter, ``y(k) = sum_{i=1..M} coeffs[i-1] @ x(k-i)``.

    Samples of ``x`` before the record are taken as zero (deviation form).

    Parameters
    ----------
    coeffs : numpy.ndarray, shape (M, ny, n)
        Impulse-response coefficients; ``coeffs[i - 1]`` multiplies ``x(k - i)``.
    x : numpy.ndarray, shape (N, n)
        Input sequence.

    Returns
    -------
    numpy.ndarray, shape (N, ny)
    """
    m, ny, n = coeffs.shape
    n_samples = x.shape[0]
    y = np.zeros((n_samples, ny))
    if n == 0 or n_samples == 0:
        return y
    for i in range(1, min(m, n_samples - 1) + 1):
        y[i:] += x[: n_samples - i] @ coeffs[i - 1].T
    return y


def _names(value: Sequence[str], what: str) -> tuple[str, ...]:
    if isinstance(value, str):
        raise ValueError(f"{what} must be a sequence of names, not a single string {value!r}")
    out = tuple(value)
    for n in out:
        if not isinstance(n, str) or not n:
            raise ValueError(f"{what} must be non-empty strings, got {n!r}")
    if len(set(out)) != len(out):
        dup = sorted({n for n in out if out.count(n) > 1})
        raise ValueError(f"{what} must be unique, duplicated: {dup}")
    return out


def _frozen_array(value: ArrayLike, what: str) -> NDArray[np.float64]:
    kind = getattr(getattr(value, "dtype", None), "kind", None)
    if kind is not None and kind not in "fiu":
        raise ValueError(f"{what} must be a real numeric array, got dtype {value.dtype}")
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a numeric array: {exc}") from None
    if arr.ndim != 3:
        raise ValueError(f"{what} must be 3-D (M, ny, n), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite (no NaN/inf)")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ImpulseResponseModel:
    """Truncated MIMO impulse-response model ``y(k) = sum_i g_i u(k-i) + gamma_i d(k-i)``.

    Instances are immutable (the arrays are read-only copies) and compare by identity; use
    :meth:`equals` to compare contents.

    Parameters
    ----------
    g : array_like, shape (M, ny, nu)
        Input impulse-response coefficients (p.u. of voltage per unit of power-factor reference);
        ``g[i - 1]`` is the paper's ``g_i``.
    gamma : array_like, shape (M, ny, nd)
        Measured-disturbance coefficients (p.u./MW for P channels, p.u./Mvar for Q channels, Q
        positive when injected); ``nd`` may be 0.
    sampling_time_s : float
        Sampling time T (s), > 0.
    output_names : sequence of str
        Controlled buses, e.g. ``"N03"``, in the order of the ``ny`` axis.
    input_names : sequence of str
        Manipulated channels, e.g. ``"pf_ref:DG4"``, in the order of the ``nu`` axis.
    disturbance_names : sequence of str
        Measured-disturbance channels, e.g. ``"p_mw:DG1"``, ``"q_mvar:DG1"``.
    operating_point : str
        Operating point identified at, e.g. ``"7am"``.
    network : str
        Name or fingerprint of the network identified on; :meth:`check_compatible` compares it.
    method : {"step", "fir-ls"}
        How the model was identified.
    plant_version, mvmpc_version, created : str
        Provenance; ``created`` defaults to the current UTC time (ISO 8601).
    info : mapping
        Free, JSON-serialisable extra information (fit quality, experiment settings...). Stored
        read-only.

    Raises
    ------
    ValueError
        On inconsistent shapes, name counts, non-positive T, non-finite coefficients, an unknown
        method or non-JSON-serialisable ``info``.
    """

    g: NDArray[np.float64]
    gamma: NDArray[np.float64]
    sampling_time_s: float
    output_names: tuple[str, ...]
    input_names: tuple[str, ...]
    disturbance_names: tuple[str, ...] = ()
    operating_point: str = ""
    network: str = ""
    method: str = "step"
    plant_version: str = ""
    mvmpc_version: str = _MVMPC_VERSION
    created: str = field(default_factory=_now_iso)
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        g = _frozen_array(self.g, "g")
        gamma = _frozen_array(self.gamma, "gamma")
        m, ny, nu = g.shape
        if m < 1:
            raise ValueError("g must have at least one coefficient (M >= 1)")
        if gamma.shape[:2] != (m, ny):
            raise ValueError(
                f"gamma must have shape (M, ny, nd) = ({m}, {ny}, nd) like g {g.shape}, "
                f"got {gamma.shape}"
            )
        outs = _names(self.output_names, "output_names")
        ins = _names(self.input_names, "input_names")
        dists = _names(self.disturbance_names, "disturbance_names")
        for names, count, what in (
            (outs, ny, "output_names (g axis 1)"),
            (ins, nu, "input_names (g axis 2)"),
            (dists, gamma.shape[2], "disturbance_names (gamma axis 2)"),
        ):
            if len(names) != count:
                raise ValueError(f"{what}: expected {count} names, got {len(names)}")
        clash = set(ins) & set(dists)
        if clash:
            raise ValueError(f"channels cannot be both input and disturbance: {sorted(clash)}")
        if isinstance(self.sampling_time_s, bool | np.bool_):
            raise ValueError(f"sampling_time_s must be a number, got {self.sampling_time_s!r}")
        try:
            t = float(self.sampling_time_s)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(
                f"sampling_time_s must be a number, got {self.sampling_time_s!r}"
            ) from None
        if not (math.isfinite(t) and t > 0.0):
            raise ValueError(f"sampling_time_s must be finite and > 0, got {self.sampling_time_s}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        for name in ("operating_point", "network", "plant_version", "mvmpc_version", "created"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"{name} must be a string, got {getattr(self, name)!r}")
        if not isinstance(self.info, Mapping):
            raise ValueError(f"info must be a mapping, got {type(self.info).__name__}")
        try:
            # Normalised through JSON so that a saved and re-loaded model is identical (tuples
            # become lists, numpy scalars are rejected).
            info = json.loads(json.dumps(dict(self.info)))
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"info must be JSON-serialisable (plain str/int/float/bool/list/dict): {exc}"
            ) from None
        set_ = object.__setattr__
        set_(self, "g", g)
        set_(self, "gamma", gamma)
        set_(self, "sampling_time_s", t)
        set_(self, "output_names", outs)
        set_(self, "input_names", ins)
        set_(self, "disturbance_names", dists)
        set_(self, "info", MappingProxyType(info))

    # ------------------------------------------------------------------ sizes
    @property
    def M(self) -> int:
        """Number of impulse-response coefficients (truncation length)."""
        return int(self.g.shape[0])

    @property
    def ny(self) -> int:
        """Number of controlled outputs."""
        return int(self.g.shape[1])

    @property
    def nu(self) -> int:
        """Number of manipulated inputs."""
        return int(self.g.shape[2])

    @property
    def nd(self) -> int:
        """Number of measured disturbances."""
        return int(self.gamma.shape[2])

    # ---------------------------------------------------------------- behaviour
    def simulate(
        self,
        u: ArrayLike,
        d: ArrayLike | None = None,
        y0_offset: ArrayLike = 0.0,
    ) -> NDArray[np.float64]:
        """Predicted output deviations for given input and disturbance sequences.

        Inputs before the record are taken as zero (deviation form), i.e. the system starts at the
        operating point. ``y[k]`` depends on ``u[:k]`` and ``d[:k]`` only.

        Parameters
        ----------
        u : array_like, shape (N, nu)
            Power-factor reference deviations, sample ``k`` applied at ``k T``.
        d : array_like, shape (N, nd), optional
            Measured disturbance deviations (MW, Mvar). May be omitted when ``nd == 0``.
        y0_offset : float or array_like of shape (ny,)
            Constant added to every predicted sample (p.u.), e.g. a known ``delta``.

        Returns
        -------
        numpy.ndarray, shape (N, ny)
            Predicted voltage deviations (p.u.).

        Raises
        ------
        ValueError
            On wrong shapes or non-finite values.
        """
        uu = np.asarray(u, dtype=float)
        if uu.ndim != 2 or uu.shape[1] != self.nu:
            raise ValueError(f"u must have shape (N, nu={self.nu}), got {uu.shape}")
        n = uu.shape[0]
        if d is None:
            if self.nd:
                raise ValueError(f"the model has nd={self.nd} disturbances: pass d (N, nd)")
            dd = np.zeros((n, 0))
        else:
            dd = np.asarray(d, dtype=float)
            if dd.shape != (n, self.nd):
                raise ValueError(f"d must have shape (N={n}, nd={self.nd}), got {dd.shape}")
        off = np.asarray(y0_offset, dtype=float)
        if off.ndim > 1 or (off.ndim == 1 and off.shape[0] != self.ny):
            raise ValueError(f"y0_offset must be scalar or of shape ({self.ny},), not {off.shape}")
        if not (np.all(np.isfinite(uu)) and np.all(np.isfinite(dd)) and np.all(np.isfinite(off))):
            raise ValueError("u, d and y0_offset must be finite")
        return fir_response(self.g, uu) + fir_response(self.gamma, dd) + off

    def step_response(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Unit step responses, ``S[i-1] = g_1 + ... + g_i`` (dynamic-matrix coefficients).

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            Shapes (M, ny, nu) and (M, ny, nd).
        """
        return np.cumsum(self.g, axis=0), np.cumsum(self.gamma, axis=0)

    def check_compatible(
        self,
        *,
        output_names: Sequence[str] | None = None,
        input_names: Sequence[str] | None = None,
        disturbance_names: Sequence[str] | None = None,
        sampling_time_s: float | None = None,
        network: str | None = None,
        rtol: float = 1e-9,
    ) -> None:
        """Raise if the model does not fit the signals, sampling time or network it is used with.

        Only the arguments given are checked. Names are compared **in order**, since the order
        fixes the rows and columns of the coefficient matrices.

        Parameters
        ----------
        output_names, input_names, disturbance_names : sequence of str, optional
            The channels the caller will feed / expects, in order.
        sampling_time_s : float, optional
            The caller's sampling time (s); compared with relative tolerance ``rtol``.
        network : str, optional
            Name/fingerprint of the network in use; must equal :attr:`network` exactly.
        rtol : float, default 1e-9
            Relative tolerance of the sampling-time comparison.

        Raises
        ------
        ModelCompatibilityError
            Listing every mismatch found.
        """
        problems: list[str] = []
        for what, mine, theirs in (
            ("output_names", self.output_names, output_names),
            ("input_names", self.input_names, input_names),
            ("disturbance_names", self.disturbance_names, disturbance_names),
        ):
            if theirs is None:
                continue
            theirs_t = tuple(theirs)
            if theirs_t != mine:
                hint = " (same names, different order)" if sorted(theirs_t) == sorted(mine) else ""
                problems.append(
                    f"{what}: model has {list(mine)}, caller has {list(theirs_t)}{hint}"
                )
        if sampling_time_s is not None and not math.isclose(
            float(sampling_time_s), self.sampling_time_s, rel_tol=rtol, abs_tol=0.0
        ):
            problems.append(
                f"sampling time: model identified with T = {self.sampling_time_s} s, "
                f"caller uses T = {sampling_time_s} s"
            )
        if network is not None and network != self.network:
            problems.append(
                f"network: model identified on {self.network!r}, caller uses {network!r}"
            )
        if problems:
            where = f" (operating point {self.operating_point!r})" if self.operating_point else ""
            raise ModelCompatibilityError(
                f"impulse-response model{where} is not compatible: " + "; ".join(problems)
            )

    def equals(self, other: object) -> bool:
        """True if ``other`` is a model with identical arrays (bitwise) and metadata.

        Parameters
        ----------
        other : object
            The object to compare with.
        """
        if not isinstance(other, ImpulseResponseModel):
            return False
        return (
            self.g.shape == other.g.shape
            and self.gamma.shape == other.gamma.shape
            and np.array_equal(self.g, other.g)
            and np.array_equal(self.gamma, other.gamma)
            and self._metadata() == other._metadata()
        )

    # -------------------------------------------------------------------- files
    def _metadata(self) -> dict[str, Any]:
        return {
            "format": FILE_FORMAT,
            "format_version": FILE_FORMAT_VERSION,
            "sampling_time_s": self.sampling_time_s,
            "output_names": list(self.output_names),
            "input_names": list(self.input_names),
            "disturbance_names": list(self.disturbance_names),
            "operating_point": self.operating_point,
            "network": self.network,
            "method": self.method,
            "plant_version": self.plant_version,
            "mvmpc_version": self.mvmpc_version,
            "created": self.created,
            "info": dict(self.info),
        }

    def content_hash(self) -> str:
        """sha256 of what the model predicts with: the coefficient arrays (dtype, shape and
        bytes) and every metadata field but ``created`` (a saved copy, or the same
        identification repeated, has the same hash; a file's own sha256 changes with its
        creation time)."""
        h = hashlib.sha256()
        for a in (self.g, self.gamma):
            arr = np.ascontiguousarray(a, dtype=np.float64)
            h.update(f"{arr.shape}".encode())
            h.update(arr.tobytes())
        meta = {k: v for k, v in self._metadata().items() if k != "created"}
        h.update(json.dumps(meta, sort_keys=True, default=repr).encode())
        return h.hexdigest()

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the model to one ``.npz`` file (no pickle), atomically.

        The file holds the arrays ``g`` and ``gamma`` and a JSON string ``metadata`` with every
        other field. The file is written exactly at ``path`` (no suffix is added).

        Parameters
        ----------
        path : str or os.PathLike
            Target file; its directory must exist.

        Returns
        -------
        pathlib.Path
            The path written.
        """
        target = Path(path)
        meta = json.dumps(self._metadata(), sort_keys=True)

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:  # a file object: np.savez would add ".npz" to a path
                np.savez(fh, g=self.g, gamma=self.gamma, metadata=np.array(meta))

        return write_atomic(target, write)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ImpulseResponseModel:
        """Read a model written by :meth:`save`.

        Parameters
        ----------
        path : str or os.PathLike
            The ``.npz`` file.

        Returns
        -------
        ImpulseResponseModel

        Raises
        ------
        ModelFileError
            If the file is missing, not a readable ``.npz``, not an mvmpc model file, lacks a field
            or holds inconsistent contents. The message names the file.
        """
        p = Path(path)
        if not p.is_file():
            raise ModelFileError(f"model file {str(p)!r} does not exist or is not a file")
        try:
            loaded = np.load(p, allow_pickle=False)
            if not isinstance(loaded, np.lib.npyio.NpzFile):
                raise ModelFileError(
                    f"model file {str(p)!r} is a single array, not an .npz archive with the "
                    f"arrays g, gamma and metadata"
                )
            with loaded as npz:
                files = set(npz.files)
                missing = [k for k in ("g", "gamma", "metadata") if k not in files]
                if missing:
                    raise ModelFileError(
                        f"model file {str(p)!r} lacks the array(s) {missing} (has {sorted(files)})"
                    )
                arrays = {k: npz[k] for k in ("g", "gamma", "metadata")}
            for k, a in arrays.items():
                if not isinstance(a, np.ndarray):
                    raise ModelFileError(
                        f"model file {str(p)!r}: {k!r} is not a .npy array inside the archive"
                    )
            g, gamma = np.array(arrays["g"]), np.array(arrays["gamma"])
            meta_arr = arrays["metadata"]
        except ModelFileError:
            raise
        except (
            OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, TypeError,
            NotImplementedError, OverflowError, MemoryError,
        ) as exc:
            raise ModelFileError(
                f"model file {str(p)!r} is not a readable .npz file: {type(exc).__name__}: {exc}"
            ) from exc
        if meta_arr.shape != () or meta_arr.dtype.kind != "U":
            raise ModelFileError(f"model file {str(p)!r}: 'metadata' is not a JSON string")
        try:
            meta = json.loads(str(meta_arr))
        except json.JSONDecodeError as exc:
            raise ModelFileError(
                f"model file {str(p)!r}: metadata is not valid JSON: {exc}"
            ) from exc
        except RecursionError:
            raise ModelFileError(
                f"model file {str(p)!r}: metadata is not valid JSON: nested too deeply"
            ) from None
        if not isinstance(meta, dict):
            raise ModelFileError(f"model file {str(p)!r}: metadata is not a JSON object")
        if meta.get("format") != FILE_FORMAT:
            raise ModelFileError(
                f"model file {str(p)!r} is not an {FILE_FORMAT} file "
                f"(format={meta.get('format')!r})"
            )
        version = meta.get("format_version")
        if version != FILE_FORMAT_VERSION or isinstance(version, bool):
            raise ModelFileError(
                f"model file {str(p)!r} has format_version {version!r}; this mvmpc reads "
                f"{FILE_FORMAT_VERSION}"
            )
        missing = [k for k in _META_KEYS if k not in meta]
        if missing:
            raise ModelFileError(f"model file {str(p)!r}: metadata lacks the field(s) {missing}")
        try:
            return cls(g=g, gamma=gamma, **{k: meta[k] for k in _META_KEYS})
        except (TypeError, ValueError, OverflowError, RecursionError) as exc:
            raise ModelFileError(f"model file {str(p)!r} holds an invalid model: {exc}") from exc
