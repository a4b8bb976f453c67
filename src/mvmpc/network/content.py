"""Content fingerprints of pandapower nets, and caches keyed by them.

Several set-up steps are pure functions of a net's content that cost far more than reading that
content: the admittance matrix (:func:`mvmpc.network.arrays.network_arrays` runs a pandapower
power flow), the OPF references. They are cached here by **what the net contains**, never by
object identity, so a net that is modified after a call gets a new entry, and two equal nets
built separately share one.

* :func:`net_fingerprint` — sha256 over every input table of a net (element tables with their
  columns, dtypes, index and values; scalar attributes such as ``f_hz``, ``sn_mva``, the
  standard types); result tables (``res_*``), pandapower's private entries (``_*``) and the
  convergence flags are left out, since they are outputs.
* :class:`ByContent` — a hashable stand-in for an unhashable object, equal to another exactly
  when their fingerprints are: the key type of the ``functools.lru_cache`` functions that need
  the object itself on a cache miss.
* :func:`shared_network_arrays` — :func:`~mvmpc.network.arrays.network_arrays` through such a
  cache. The arrays are shared between callers, so they are returned **read-only** (numpy's
  ``writeable`` flag off, also on the sparse matrix's buffers): a caller that tried to modify
  them in place would get a ``ValueError`` instead of corrupting another caller's plant.
"""

from __future__ import annotations

import dataclasses
import hashlib
from functools import lru_cache
from typing import Any

import numpy as np
import pandapower as pp
import pandas as pd

from mvmpc.network.arrays import NetworkArrays, network_arrays

__all__ = ["ByContent", "net_fingerprint", "shared_network_arrays"]

#: Entries of a pandapower net that are results of a computation, not input content.
_OUTPUT_KEYS = frozenset({"converged", "OPF_converged"})


def net_fingerprint(net: pp.pandapowerNet) -> str:
    """sha256 (hex) of the input content of ``net``.

    Two nets have the same fingerprint when every input table has the same columns, dtypes,
    index and values and every scalar entry the same ``repr``. A difference anywhere gives a
    different fingerprint (up to a sha256 / 64-bit-per-row hash collision).

    Parameters
    ----------
    net : pandapowerNet
        The network.
    """
    h = hashlib.sha256()
    for key in sorted(k for k in net.keys() if not k.startswith(("_", "res_"))):
        if key in _OUTPUT_KEYS:
            continue
        value = net[key]
        h.update(b"\x00" + key.encode())
        if isinstance(value, pd.DataFrame):
            h.update(repr([(str(c), str(t)) for c, t in value.dtypes.items()]).encode())
            if len(value):
                rows = pd.util.hash_pandas_object(value, index=True, categorize=False)
                h.update(rows.to_numpy().tobytes())
        else:
            h.update(repr(value).encode())
    return h.hexdigest()


class ByContent:
    """A hashable key standing for ``obj`` by its content ``fingerprint``.

    ``obj`` is only there so that the cached function can compute its value on a miss; the
    function drops it afterwards (:meth:`release`) so that the cache keeps no reference to the
    caller's object.

    Parameters
    ----------
    obj : object
        The object the key stands for (dropped by :meth:`release`).
    fingerprint : str
        Its content fingerprint (e.g. :func:`net_fingerprint`).
    """

    __slots__ = ("fingerprint", "obj")

    def __init__(self, obj: Any, fingerprint: str) -> None:
        self.obj = obj
        self.fingerprint = fingerprint

    def __hash__(self) -> int:
        return hash(self.fingerprint)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ByContent) and other.fingerprint == self.fingerprint

    def release(self) -> Any:
        """The object, and forget it."""
        obj, self.obj = self.obj, None
        return obj


def _read_only(a: Any) -> Any:
    if isinstance(a, np.ndarray):
        a = a.view()
        a.setflags(write=False)
    return a


@lru_cache(maxsize=64)
def _arrays_of(key: ByContent) -> NetworkArrays:
    arr = network_arrays(key.release())
    ybus = arr.ybus.copy()
    for buf in (ybus.data, ybus.indices, ybus.indptr):
        buf.setflags(write=False)
    fields = {f.name: _read_only(getattr(arr, f.name)) for f in dataclasses.fields(arr)}
    fields["ybus"] = ybus
    return NetworkArrays(**fields)


def shared_network_arrays(net: pp.pandapowerNet) -> NetworkArrays:
    """:func:`~mvmpc.network.arrays.network_arrays` of ``net``, cached by its content.

    Parameters
    ----------
    net : pandapowerNet
        The network (not modified).

    Returns
    -------
    NetworkArrays
        Read-only: every numpy array and the buffers of ``ybus`` have ``writeable=False``
        (copy before modifying). Equal to what ``network_arrays(net)`` returns.
    """
    return _arrays_of(ByContent(net, net_fingerprint(net)))
