"""Sign conventions and unit conversions used everywhere in mvmpc.

Stated once here; every module imports these helpers instead of re-deriving them.

* Generator reactive power is positive when **injected** into the network (pandapower's sgen
  convention: ``q_mvar > 0`` is injection).
* A power-factor reference ``pf`` lies in ``(0, 1]`` and always means **absorbing** (under-excited)
  operation, as in the paper (bounds 0.6 ... 1): ``Q = -P * tan(acos(pf))``. ``pf = 1`` is unity.
* Voltages are in p.u. of the bus nominal voltage; powers in MW / Mvar unless a name says ``_pu``.
* OLTC tap positions are integers; the tap changer sits on the HV winding, so a **higher** tap
  position **lowers** the MV busbar voltage.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def q_from_pf(p_mw: ArrayLike, pf: ArrayLike) -> NDArray[np.float64]:
    """Reactive power of a DG that runs at an absorbing power factor.

    Parameters
    ----------
    p_mw : array_like
        Active power (MW, positive when generating).
    pf : array_like
        Power factor in (0, 1]; absorbing (under-excited) convention.

    Returns
    -------
    numpy.ndarray
        Reactive power (Mvar, positive when injected), ``-P * tan(acos(pf))``: ``<= 0`` for P >= 0.

    Raises
    ------
    ValueError
        If any power factor is outside (0, 1] or not finite.
    """
    p = np.asarray(p_mw, dtype=float)
    f = np.asarray(pf, dtype=float)
    if not np.all(np.isfinite(f)) or np.any(f <= 0.0) or np.any(f > 1.0):
        raise ValueError(f"power factor must be in (0, 1], got {f}")
    return -p * np.sqrt(1.0 - f * f) / f


def pf_from_pq(p_mw: ArrayLike, q_mvar: ArrayLike) -> NDArray[np.float64]:
    """Power factor ``|P| / |S|`` of an operating point (1 where S = 0).

    The sign of Q is not encoded; callers that need the absorbing convention check ``Q <= 0``.
    """
    p = np.abs(np.asarray(p_mw, dtype=float))
    q = np.asarray(q_mvar, dtype=float)
    s = np.hypot(p, q)
    out = np.ones_like(s)
    np.divide(p, s, out=out, where=s > 0.0)
    return out
