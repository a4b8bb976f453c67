"""Time-series recording of a run, in the column format every mvmpc output uses.

Columns: ``t_s``; ``vm_pu:<bus>`` for every recorded bus; ``p_mw:<DG>``, ``q_mvar:<DG>``
(+ injected) and ``pf_ref:<DG>`` (absorbing; NaN when the DG runs on a Q reference); ``tap_pos``
(the first OLTC's position); on a net with several OLTCs (one per HV/MV substation) also
``tap_pos:<transformer>`` for every one of them; and any extra scalar channels a runner adds
(``eps1``, ``eps2``, ``qp_status``, ``qp_time_s``, ``v_ref:<bus>``, ...).
Rows are appended as numpy arrays (no pandas in the loop); :meth:`to_frame` builds the table once.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from mvmpc.csv_files import write_csv
from mvmpc.signals import Measurement


class TimeSeriesRecorder:
    """Collects one row per sample.

    Parameters
    ----------
    buses : sequence of str
        Buses whose voltages are recorded, in column order.
    dgs : sequence of str
        DGs whose P, Q and pf reference are recorded.
    extra : sequence of str
        Names of extra scalar channels, in column order.
    oltcs : sequence of str
        The OLTCs whose positions get a ``tap_pos:<name>`` column each (a net with several).
    """

    def __init__(self, buses: Sequence[str], dgs: Sequence[str], extra: Sequence[str] = (),
                 oltcs: Sequence[str] = ()) -> None:
        self.buses = tuple(buses)
        self.dgs = tuple(dgs)
        self.extra = tuple(extra)
        self.oltcs = tuple(oltcs)
        self.columns = (
            ["t_s"]
            + [f"vm_pu:{b}" for b in self.buses]
            + [f"p_mw:{d}" for d in self.dgs]
            + [f"q_mvar:{d}" for d in self.dgs]
            + [f"pf_ref:{d}" for d in self.dgs]
            + ["tap_pos"]
            + [f"tap_pos:{n}" for n in self.oltcs]
            + list(self.extra)
        )
        self._rows: list[np.ndarray] = []

    def add(self, m: Measurement, pf_ref: Sequence[float], extra: Sequence[float] = ()) -> None:
        """Append a sample: ``m`` must report ``self.buses`` and ``self.dgs`` in that order."""
        if len(extra) != len(self.extra):
            raise ValueError(f"expected {len(self.extra)} extra values, got {len(extra)}")
        p, q = m.dg(self.dgs) if m.dg_names != self.dgs else (m.p_mw, m.q_mvar)
        vm = m.vm_pu if m.bus_names == self.buses else m.vm(self.buses)
        taps = [m.tap(n) for n in self.oltcs]
        self._rows.append(np.concatenate(([m.t_s], vm, p, q, pf_ref, [m.tap_pos], taps, extra)))

    def __len__(self) -> int:
        return len(self._rows)

    def to_frame(self) -> pd.DataFrame:
        """All samples as a DataFrame (``tap_pos`` as integers)."""
        data = np.vstack(self._rows) if self._rows else np.zeros((0, len(self.columns)))
        df = pd.DataFrame(data, columns=self.columns)
        for c in ["tap_pos", *(f"tap_pos:{n}" for n in self.oltcs)]:
            df[c] = df[c].round().astype(int)
        return df

    def write_csv(self, path: str | Path) -> Path:
        """Write the table as CSV (full float precision)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_csv(self.to_frame(), path)
        return path
