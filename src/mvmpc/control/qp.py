"""A small QP layer: a solver-independent result type and a set-up-once DAQP wrapper.

Problem form (the one DAQP uses natively)::

    minimise    0.5 x' H x + f' x
    subject to  blower[:ms]  <=  x[:ms]  <= bupper[:ms]        (simple bounds, ms = n_simple)
                blower[ms:]  <=  A x     <= bupper[ms:]         (general rows)

``±inf`` entries mean "no bound".  The multipliers ``lam`` returned by DAQP follow the convention
``H x + f + C' lam = 0`` with ``C = [I_ms 0; A]``: ``lam_i > 0`` when the *upper* bound of row ``i``
is active, ``lam_i < 0`` when the *lower* bound is active, ``0`` otherwise.

:class:`DAQPSolver` wraps ``daqp.Model`` (DAQP >= 0.11): the workspace is allocated once in
``__init__`` (``Model.setup``); afterwards only the vectors ``f``, ``bupper`` and ``blower`` are
changed (``Model.update``) and the problem is re-solved, warm-started from the previous working
set.  The exit flag of *every* ``update`` and ``solve`` is checked; a failed update is reported as a
failed solve (DAQP would otherwise silently solve the previously set-up problem).

With ``whiten=True`` the solver hands DAQP the same QP in whitened variables: when ``H`` couples
only a leading block of ``k`` variables (``H[k:, k:]`` diagonal, ``H[:k, k:] = 0``, as in an MPC
whose inputs are coupled by the move penalty and whose slacks are not), that block is replaced by
``z = R x[:k]`` with ``R`` the Cholesky factor of ``H[:k, :k]``. DAQP's factor of the Hessian is
then diagonal, so a new ``A`` costs it a scaling of the rows instead of a triangular product per row
(``O(m n)`` instead of ``O(m n^2)``), and its updates and iterations are cheaper. The ``k`` simple
bounds of the block become general rows ``R^-1 z``. Everything the caller sees (``vectors``,
``problem``, ``x``, ``lam``, residuals) stays in the original variables and rows.

The primal feasibility tolerance defaults to ``1e-9``: DAQP's own default (``1e-6``) gave a visibly
wrong answer on an ill-conditioned MPC QP on this project's machines (see the field notes).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import daqp
import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from mvmpc.control.finite import all_finite

__all__ = ["DAQP_EXIT_STATUS", "DAQPSolver", "QPProblem", "QPResult", "primal_residual"]

#: DAQP exit flags (``include/constants.h`` of DAQP 0.11) and the status strings used here.
DAQP_EXIT_STATUS: dict[int, str] = {
    2: "soft_optimal",
    1: "optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration_limit",
    -5: "nonconvex",
    -6: "overdetermined_initial_active_set",
    -7: "time_limit",
    -8: "unsupported",
}

#: Exit flags accepted as a solution.  ``2`` (soft optimal) only arises with soft constraints
#: (``sense = 8``), which this layer never sets; it is accepted for completeness.
_SUCCESS_FLAGS = frozenset({1, 2})


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})  # the row sums vectorise
def _residual_kernel(A, x, bl, bu, ms):  # pragma: no cover - compiled
    """:func:`primal_residual` for ``C = [I_ms 0; A]`` without forming ``C``: one pass over
    ``A``'s rows (the simple bounds cost nothing); NaN anywhere gives inf."""
    worst = 0.0
    for i in range(ms):
        v = max(bl[i] - x[i], x[i] - bu[i])
        if v != v:
            return np.inf
        worst = max(worst, v)
    n = x.shape[0]
    for r in range(A.shape[0]):
        ax = 0.0
        for j in range(n):
            ax += A[r, j] * x[j]
        v = max(bl[ms + r] - ax, ax - bu[ms + r])
        if v != v:
            return np.inf
        worst = max(worst, v)
    return worst


@njit(cache=True, nogil=True)
def _screen_kernel(f, bl, bu):  # pragma: no cover - compiled
    """True when ``f`` is finite and no bound is NaN, +inf below or -inf above (which DAQP
    cannot take)."""
    for v in f:
        if not np.isfinite(v):
            return False
    for i in range(bl.shape[0]):
        lo, hi = bl[i], bu[i]
        if lo != lo or hi != hi or lo == np.inf or hi == -np.inf:
            return False
    return True


def _coupled_block(H: NDArray[np.float64]) -> int:
    """The smallest ``k`` with ``H[k:, k:]`` diagonal and ``H[:k, k:]`` zero (0: ``H`` diagonal)."""
    off = H.copy()
    np.fill_diagonal(off, 0.0)
    rows = np.flatnonzero(np.any(off != 0.0, axis=1))
    return int(rows[-1]) + 1 if rows.size else 0


@njit(cache=True, nogil=True)
def _whiten_vectors(f, bl, bu, ri, k, ms, fd, bld, bud):  # pragma: no cover - compiled
    """The vectors of the original QP in the whitened one's layout (module docstring): DAQP's
    variables are ``[x[k:], z]``, its rows ``[simple bounds of x[k:ms], rows of x[:k], A]``.
    Returns :func:`_screen_kernel`'s verdict on the original vectors (written either way)."""
    n = f.shape[0]
    ok = True
    for j in range(k, n):
        fd[j - k] = f[j]
        if not np.isfinite(f[j]):
            ok = False
    for i in range(k):  # R^-T f[:k]: column i of R^-1 (upper triangular)
        acc = 0.0
        for j in range(i + 1):
            acc += ri[j, i] * f[j]
        fd[n - k + i] = acc
        if not np.isfinite(f[i]):
            ok = False
    m = bl.shape[0]
    p = 0
    for part in range(3):
        a, b = (k, ms) if part == 0 else ((0, k) if part == 1 else (ms, m))
        for j in range(a, b):
            lo, hi = bl[j], bu[j]
            bld[p] = lo
            bud[p] = hi
            p += 1
            if lo != lo or hi != hi or lo == np.inf or hi == -np.inf:
                ok = False
    return ok


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _unwhiten_residual(y, ri, k, x, A, bl, bu, ms):  # pragma: no cover - compiled
    """``x = [R^-1 z, y[:n-k]]`` of DAQP's solution ``y = [x[k:], z]``, written into ``x``, and
    :func:`primal_residual` of it in the original rows (inf for a non-finite ``x``)."""
    n = y.shape[0]
    for i in range(k):
        acc = 0.0
        for j in range(i, k):
            acc += ri[i, j] * y[n - k + j]
        x[i] = acc
    for j in range(k, n):
        x[j] = y[j - k]
    for j in range(n):
        if not np.isfinite(x[j]):
            return np.inf
    return _residual_kernel(A, x, bl, bu, ms)


@dataclass(frozen=True)
class QPProblem:
    """Snapshot of one QP in the form documented in the module docstring.

    Attributes
    ----------
    H : ndarray, shape (n, n)
        Symmetric positive-definite Hessian.
    f : ndarray, shape (n,)
        Linear cost.
    A : ndarray, shape (mA, n)
        General constraint rows.
    blower, bupper : ndarray, shape (n_simple + mA,)
        Lower / upper bounds (simple bounds first); ``±inf`` means unbounded.
    n_simple : int
        Number of leading variables with simple bounds.
    """

    H: NDArray[np.float64]
    f: NDArray[np.float64]
    A: NDArray[np.float64]
    blower: NDArray[np.float64]
    bupper: NDArray[np.float64]
    n_simple: int

    @property
    def C(self) -> NDArray[np.float64]:
        """Full constraint matrix ``[I_ms 0; A]``, shape (n_simple + mA, n)."""
        n = self.H.shape[0]
        return np.vstack([np.eye(self.n_simple, n), self.A])

    def objective(self, x: ArrayLike) -> float:
        """``0.5 x' H x + f' x``.

        Parameters
        ----------
        x : array_like, shape (n,)
            The point.
        """
        xv = np.asarray(x, dtype=float)
        return float(0.5 * xv @ self.H @ xv + self.f @ xv)


@dataclass(slots=True)
class QPResult:
    """Outcome of one QP solve (in the style of ``qpsolvers.Solution``, a plain record: a
    frozen dataclass cost a control step 1.4 µs to build, a slotted one 0.25 µs).

    Attributes
    ----------
    x : ndarray or None
        Primal solution, ``None`` if the solver returned nothing usable.
    status : str
        Human-readable status (``"optimal"``, ``"infeasible"``, ``"iteration_limit"``, ...,
        ``"update_failed"``, ``"nonfinite_data"``, ``"exception"``).
    exitflag : int
        Raw solver exit flag (DAQP convention: ``1`` optimal, ``< 0`` failure).
    iterations : int
        Active-set iterations (0 if the solver was not called).
    solve_time_s : float
        Wall-clock time of the solve call (s), Python overhead of the wrapper included.
    primal_residual : float
        Largest bound violation ``max(blower - Cx, Cx - bupper, 0)`` at ``x`` (``inf`` if no x).
    objective : float
        ``0.5 x' H x + f' x`` at ``x`` (``nan`` if no x).
    lam : ndarray or None
        Multipliers, DAQP sign convention (see module docstring).
    message : str
        Extra detail for failures (empty on success).
    """

    x: NDArray[np.float64] | None
    status: str
    exitflag: int
    iterations: int
    solve_time_s: float
    primal_residual: float
    objective: float
    lam: NDArray[np.float64] | None = None
    message: str = field(default="")

    @property
    def found(self) -> bool:
        """True if the solver reported success and returned a finite ``x``."""
        return (
            self.exitflag in _SUCCESS_FLAGS
            and self.x is not None
            and all_finite(np.asarray(self.x, dtype=float))
        )


def primal_residual(
    x: NDArray[np.float64],
    A: NDArray[np.float64],
    blower: NDArray[np.float64],
    bupper: NDArray[np.float64],
    n_simple: int,
) -> float:
    """Largest bound violation of ``x`` (0 if feasible), in the units of the constraints.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Candidate point.
    A : ndarray, shape (mA, n)
        General rows.
    blower, bupper : ndarray, shape (n_simple + mA,)
        Bounds, simple bounds first.
    n_simple : int
        Number of simple bounds.

    Returns
    -------
    float
        ``max(0, max(blower - Cx), max(Cx - bupper))``.
    """
    cx = np.concatenate([x[:n_simple], A @ x])
    if cx.size == 0:
        return 0.0
    # inf bounds give -inf terms (never NaN for finite x); NaN bounds propagate to NaN -> inf.
    worst = float(np.max(np.maximum(blower - cx, cx - bupper)))
    return float("inf") if np.isnan(worst) else max(0.0, worst)


def _fresh(a: ArrayLike) -> NDArray[np.float64]:
    """``a`` as a float array that owns its data (DAQP returns new arrays: no copy then)."""
    arr = np.asarray(a, dtype=float)
    return arr if arr.flags.owndata else arr.copy()


class DAQPSolver:
    """A DAQP workspace set up once; only ``f`` and the bounds change between solves.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Symmetric positive-definite Hessian (fixed for the life of the solver).
    f : array_like, shape (n,)
        Initial linear cost.
    A : array_like, shape (mA, n)
        General constraint rows (fixed).
    blower, bupper : array_like, shape (n_simple + mA,)
        Initial bounds; ``±inf`` allowed.
    primal_tol : float, default 1e-9
        DAQP primal feasibility tolerance.
    iter_limit : int, default 1000
        DAQP iteration limit (a step that hits it is reported as failed).
    whiten : bool, default False
        Solve in whitened variables (module docstring): for an ``H`` that couples a leading
        block of variables only, which must all carry simple bounds. Same solutions (to
        round-off), cheaper constraint-matrix updates and solves.

    Raises
    ------
    ValueError
        On inconsistent shapes, non-finite ``H``/``A``/``f``, if DAQP's set-up fails, or, with
        ``whiten``, if the coupled block is not positive definite or has variables without
        simple bounds.

    Notes
    -----
    ``n_simple = len(bupper) - A.shape[0]`` leading variables carry simple bounds, exactly as in
    ``daqp.solve``.  Arrays passed to :meth:`update` are copied into preallocated buffers,
    except the solver's own buffers (:attr:`vectors`), which a caller may fill in place.
    """

    def __init__(
        self,
        H: ArrayLike,
        f: ArrayLike,
        A: ArrayLike,
        blower: ArrayLike,
        bupper: ArrayLike,
        *,
        primal_tol: float = 1e-9,
        iter_limit: int = 1000,
        whiten: bool = False,
    ) -> None:
        self._H = np.array(H, dtype=float, order="C")
        self._A = np.array(A, dtype=float, order="C")
        self._f = np.array(f, dtype=float)
        self._bl = np.array(blower, dtype=float)
        self._bu = np.array(bupper, dtype=float)
        n = self._H.shape[0]
        if self._H.shape != (n, n):
            raise ValueError(f"H must be square, got shape {self._H.shape}")
        if self._A.ndim != 2 or self._A.shape[1] != n:
            raise ValueError(f"A must have shape (mA, {n}), got {self._A.shape}")
        if self._f.shape != (n,):
            raise ValueError(f"f must have shape ({n},), got {self._f.shape}")
        if self._bl.shape != self._bu.shape or self._bu.ndim != 1:
            raise ValueError("blower and bupper must be 1-D with equal length")
        self.n_simple = self._bu.size - self._A.shape[0]
        if not 0 <= self.n_simple <= n:
            raise ValueError(
                f"len(bupper) - A.shape[0] = {self.n_simple} simple bounds, must be in [0, {n}]"
            )
        if not (np.all(np.isfinite(self._H)) and np.all(np.isfinite(self._A))):
            raise ValueError("H and A must be finite")
        if not np.allclose(self._H, self._H.T, rtol=1e-12, atol=1e-12 * np.abs(self._H).max()):
            raise ValueError("H must be symmetric")
        if not np.all(np.isfinite(self._f)):
            raise ValueError("f must be finite")
        self.n = n
        self.primal_tol = float(primal_tol)
        self.iter_limit = int(iter_limit)
        self._k = _coupled_block(self._H) if whiten else 0
        if self._k:
            self._setup_whitening()
            data = (self._dH, self._df, self._dA, self._dbu, self._dbl)
        else:
            data = (self._H, self._f, self._A, self._bu, self._bl)
        self._model = daqp.Model()
        flag, _ = self._model.setup(*data)
        if flag < 0:
            raise ValueError(
                f"DAQP setup failed with exitflag {flag} "
                f"({DAQP_EXIT_STATUS.get(flag, 'unknown')}); is H positive definite?"
            )
        self._model.settings = {"primal_tol": self.primal_tol, "iter_limit": self.iter_limit}
        self._pending_update_flag = 0
        self._H_half = 0.5 * self._H
        self._Hx = np.empty(n)

    def _setup_whitening(self) -> None:
        """DAQP's copy of the QP in whitened variables (module docstring)."""
        k, n, ms = self._k, self.n, self.n_simple
        if k > ms:
            raise ValueError(f"whiten: H couples the first {k} variables, but only {ms} carry "
                             f"simple bounds")
        try:
            r = np.linalg.cholesky(self._H[:k, :k]).T  # upper: H_kk = R' R
        except np.linalg.LinAlgError:
            raise ValueError("whiten: the coupled block of H is not positive definite") from None
        self._ri = np.triu(np.linalg.inv(np.triu(r)))  # upper triangular, as the kernels read it
        self._dH = np.diag(np.concatenate([np.diag(self._H)[k:], np.ones(k)]))
        self._df = np.empty(n)
        self._dbl = np.empty(self._bl.size)
        self._dbu = np.empty(self._bu.size)
        self._dA = np.zeros((k + self._A.shape[0], n))
        self._dA[:k, n - k:] = self._ri
        self._whiten_matrix()
        _whiten_vectors(self._f, self._bl, self._bu, self._ri, k, ms, self._df, self._dbl,
                        self._dbu)

    def _whiten_matrix(self) -> None:
        """DAQP's general rows from ``self._A``: ``[A[:, k:], A[:, :k] R^-1]`` below the block's
        bound rows."""
        k, n = self._k, self.n
        self._dA[k:, :n - k] = self._A[:, k:]
        np.matmul(self._A[:, :k], self._ri, out=self._dA[k:, n - k:])

    @property
    def vectors(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The solver's own ``(f, blower, bupper)`` buffers (no copy), for in-place writes.

        Writing into them changes nothing in DAQP by itself: call :meth:`update` afterwards (with
        these very arrays, which are then not copied, or with no arguments); until then
        :attr:`problem` shows the new values but :meth:`solve` still solves the last updated QP.
        """
        return self._f, self._bl, self._bu

    @property
    def H(self) -> NDArray[np.float64]:
        """The Hessian in use (the solver's own array: read, do not write)."""
        return self._H

    @property
    def problem_shape(self) -> tuple[int, int]:
        """``(variables, general constraint rows)``."""
        return self.n, self._A.shape[0]

    @property
    def problem(self) -> QPProblem:
        """A copy of the currently set-up QP."""
        return QPProblem(
            H=self._H.copy(),
            f=self._f.copy(),
            A=self._A.copy(),
            blower=self._bl.copy(),
            bupper=self._bu.copy(),
            n_simple=self.n_simple,
        )

    def set_constraint_matrix(self, A: ArrayLike) -> None:
        """Replace the general constraints' matrix (same shape), keeping ``H``, the vectors and
        DAQP's working set: cheaper than a new set-up (DAQP refreshes only ``A R^-1``).

        Parameters
        ----------
        A : array_like, shape (m - n_simple, n)
            The new general-constraint matrix, finite, same shape as before.

        Raises
        ------
        ValueError
            If ``A`` has another shape or a non-finite entry, or DAQP refuses it.
        """
        a = np.asarray(A, dtype=float)
        if a.shape != self._A.shape or not np.all(np.isfinite(a)):
            raise ValueError(f"A must be finite with shape {self._A.shape}")
        self._A[...] = a
        if self._k:
            self._whiten_matrix()
            flag = int(self._model.update(A=self._dA))
        else:
            flag = int(self._model.update(A=self._A))
        if flag < 0:
            raise ValueError(f"DAQP update of A failed with exitflag {flag} "
                             f"({DAQP_EXIT_STATUS.get(flag, 'unknown')})")

    def update(
        self,
        f: ArrayLike | None = None,
        blower: ArrayLike | None = None,
        bupper: ArrayLike | None = None,
    ) -> None:
        """Replace some of the vectors (copied into the preallocated buffers).

        Failures (non-finite ``f``, crossed bounds) do not raise: they are reported by the next
        :meth:`solve` as a failed :class:`QPResult`, so a control loop never crashes here.

        Parameters
        ----------
        f : array_like, shape (n,), optional
            New linear cost; None keeps it.
        blower, bupper : array_like, shape (m,), optional
            New lower and upper constraint bounds; None keeps them.
        """
        if f is not None and f is not self._f:
            self._f[:] = f
        if blower is not None and blower is not self._bl:
            self._bl[:] = blower
        if bupper is not None and bupper is not self._bu:
            self._bu[:] = bupper
        self._pending_update_flag = 0
        # non-finite f, NaN bounds, +inf below or -inf above (infeasible anyway) never reach DAQP
        if self._k:
            ok = _whiten_vectors(self._f, self._bl, self._bu, self._ri, self._k, self.n_simple,
                                 self._df, self._dbl, self._dbu)
            f, bl, bu = self._df, self._dbl, self._dbu
        else:
            ok = _screen_kernel(self._f, self._bl, self._bu)
            f, bl, bu = self._f, self._bl, self._bu
        if not ok:
            self._pending_update_flag = -100  # marker: non-finite data, not sent to DAQP
            return
        self._pending_update_flag = int(self._model.update(f=f, bupper=bu, blower=bl))

    def _unwhiten_lam(self, lam_d: ArrayLike) -> NDArray[np.float64]:
        """DAQP's multipliers, in its row order (:func:`_whiten_vectors`), in the original one:
        a bound row of the block is the bound of the same variable, so its multiplier is it."""
        k, ms = self._k, self.n_simple
        d = np.asarray(lam_d, dtype=float)
        lam = np.empty_like(d)
        lam[k:ms] = d[:ms - k]
        lam[:k] = d[ms - k:ms]
        lam[ms:] = d[ms:]
        return lam

    def _primal_residual(self, x: NDArray[np.float64]) -> float:
        """:func:`primal_residual` of a finite ``x`` for the current bounds (compiled, no
        temporaries)."""
        return float(_residual_kernel(self._A, x, self._bl, self._bu, self.n_simple))

    def _objective(self, x: NDArray[np.float64]) -> float:
        """``0.5 x' H x + f' x`` as ``x' (0.5 H x + f)``."""
        hx = np.dot(self._H_half, x, out=self._Hx)
        return float(x.dot(np.add(hx, self._f, out=hx)))

    def _failure(self, status: str, exitflag: int, t0: float, message: str) -> QPResult:
        return QPResult(
            x=None,
            status=status,
            exitflag=exitflag,
            iterations=0,
            solve_time_s=time.perf_counter() - t0,
            primal_residual=float("inf"),
            objective=float("nan"),
            lam=None,
            message=message,
        )

    def solve(self, objective: bool = True, multipliers: bool = True) -> QPResult:
        """Solve the current QP; never raises on solver failure.

        Parameters
        ----------
        objective : bool, default True
            Evaluate the objective at the solution (``QPResult.objective``; NaN when False,
            which saves a matrix-vector product per solve).
        multipliers : bool, default True
            Return the multipliers (``QPResult.lam``; None when False, which saves a copy per
            solve).

        Returns
        -------
        QPResult
            ``found`` is True only if DAQP's exit flag is a success flag and ``x`` is finite.
        """
        t0 = time.perf_counter()
        if self._pending_update_flag == -100:
            return self._failure("nonfinite_data", -100, t0, "non-finite f or NaN bound")
        if self._pending_update_flag < 0:
            flag = self._pending_update_flag
            return self._failure(
                "update_failed", flag, t0, f"daqp.Model.update returned {flag} (crossed bounds?)"
            )
        try:
            x, _fval, flag, info = self._model.solve()
        except Exception as exc:  # pragma: no cover - defensive: the C layer should not raise
            return self._failure("exception", -99, t0, repr(exc))
        dt = time.perf_counter() - t0
        flag = int(flag)
        status = DAQP_EXIT_STATUS.get(flag) or f"unknown_exitflag_{flag}"
        lam = info["lam"] if multipliers else None
        if self._k:
            y, x = x, np.empty(self.n)
            residual = float(_unwhiten_residual(y, self._ri, self._k, x, self._A, self._bl,
                                                self._bu, self.n_simple))
            found = flag in _SUCCESS_FLAGS and residual != math.inf
            if found and lam is not None:
                lam = self._unwhiten_lam(lam)
        else:
            x = _fresh(x)
            found = flag in _SUCCESS_FLAGS and all_finite(x)
            residual = self._primal_residual(x) if found else math.inf
        if found:
            return QPResult(
                x=x,
                status=status,
                exitflag=flag,
                iterations=int(info["iterations"]),
                solve_time_s=dt,
                primal_residual=residual,
                objective=self._objective(x) if objective else float("nan"),
                lam=None if lam is None else _fresh(lam),
            )
        return QPResult(
            x=None,
            status=status,
            exitflag=flag,
            iterations=int(info.get("iterations", 0)),
            solve_time_s=dt,
            primal_residual=float("inf"),
            objective=float("nan"),
            lam=None,
            message=f"DAQP exitflag {flag}",
        )
