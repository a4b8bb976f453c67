"""What both plants (RMS and quasi-static) share: errors, input checks, event handling and the
public read/command interface.

:class:`EventHandling` queues, validates and executes the timed :mod:`mvmpc.plant.events` and the
OLTC commands the same way for every plant, and sets dense exogenous inputs
(:meth:`EventHandling.set_exogenous`); a plant supplies the state it acts on and three hooks,
``_loads_changed()``, ``_set_online(i, online)`` and ``_set_p_refs(p_mw)``.

:class:`PlantBase` adds what a controller or a recorder calls (``t_s``, ``tap_pos``, ``measure``,
``apply``, ``references``, ``pf_references``, ``load_power``, ``losses_mw``, ``tap_positions``)
on top of a few
state hooks each plant implements: ``_bus_voltages()``, ``_dg_output_mw()``, ``_dg_refs()``,
``_set_dg_pf(i, kpf)``, ``_set_dg_q(i, q_mvar)``, ``_set_dg_p(i, p_mw)`` and ``_grid_powers_at(v)``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from mvmpc.network.arrays import NetworkModelError
from mvmpc.network.benchmark import oltc_names
from mvmpc.network.net_copy import copy_net
from mvmpc.plant.events import (
    DGPowerStep,
    DGReconnect,
    DGReference,
    DGTrip,
    Event,
    LoadDisconnect,
    LoadReconnect,
    LoadScale,
    LoadSet,
    TapCommand,
    TapFreed,
    TapStuck,
)
from mvmpc.signals import Measurement, Setpoints


class SimulationError(RuntimeError):
    """The simulation diverged or collapsed; the message names the time and the bus or machine."""

    def __init__(self, message: str, t_s: float, where: str) -> None:
        super().__init__(message)
        self.t_s = t_s
        self.where = where


def kpf(pf: float) -> float:
    """``tan(acos(pf))``: absorbed Mvar per MW at the absorbing power factor ``pf``."""
    return math.tan(math.acos(pf))


def check_pf(pf: float, name: str) -> float:
    """``pf``; ValueError unless it is a number in (0, 1]."""
    if not (isinstance(pf, int | float) and math.isfinite(pf) and 0.0 < pf <= 1.0):
        raise ValueError(f"power factor of {name} must be in (0, 1] (absorbing), got {pf!r}")
    return pf


def check_finite(v: float, what: str) -> float:
    """``v``; ValueError unless it is a finite number."""
    if not (isinstance(v, int | float) and math.isfinite(v)):
        raise ValueError(f"{what} must be a finite number, got {v!r}")
    return v


@njit(cache=True, nogil=True)
def _scaled_loads(nominal, sp, sq, load_set):  # pragma: no cover - compiled
    """The loads' new consumption ``nominal.real sp + 1j nominal.imag sq`` written into
    ``load_set`` when the scales are finite and ``>= 0``: 1 if it changed, 0 if not, -1 (nothing
    written: the caller's checks say what is wrong) otherwise."""
    n = nominal.shape[0]
    for j in range(n):
        if not (np.isfinite(sp[j]) and np.isfinite(sq[j]) and sp[j] >= 0.0 and sq[j] >= 0.0):
            return -1
    changed = 0
    for j in range(n):
        new = complex(nominal[j].real * sp[j], nominal[j].imag * sq[j])
        if new != load_set[j]:
            changed = 1
    if changed:
        for j in range(n):
            load_set[j] = complex(nominal[j].real * sp[j], nominal[j].imag * sq[j])
    return changed


@njit(cache=True, nogil=True)
def losses_kernel(v, load_bus, load_v0, load_on, load_set, z, i, n, p_gen, slacks, sr_ptr,
                  sr_idx, sr_val, base):  # pragma: no cover - compiled
    """Active losses (MW) at bus voltages ``v``: the grids' injection (the slacks' rows of
    ``Ybus``, compressed rows ``sr_*``) plus the DGs' ``p_gen`` (MW) less the loads' P at their
    voltage (ZIP shares ``z, i``, exponent ``n`` of the rest, relative to ``load_v0``; the set
    consumption ``load_set`` in system p.u.). One pass, the sums left to right (numpy's pairwise
    sums differ in the last bits): at every recorded sample of both plants."""
    e = 1.0 - z - i
    p_load = 0.0
    for j in range(load_bus.shape[0]):
        r = abs(v[load_bus[j]]) / load_v0[j]
        f = 0.0
        if z != 0.0:
            f += z * (r * r)
        if i != 0.0:
            f += i * r
        if e != 0.0:
            f += e * (r if n == 1.0 else r ** n)
        s0 = load_set[j].real * base if load_on[j] else 0.0
        p_load += s0 * f
    p_grid = 0.0
    for k in range(slacks.shape[0]):
        acc = 0j
        for m in range(sr_ptr[k], sr_ptr[k + 1]):
            acc += sr_val[m] * v[sr_idx[m]]
        p_grid += (v[slacks[k]] * np.conj(acc)).real * base
    return p_grid + p_gen - p_load


def check_vector(values: ArrayLike, n: int, what: str, *, minimum: float = 0.0) -> np.ndarray:
    """``values`` as a float array of shape ``(n,)``; ValueError naming ``what`` unless every
    entry is finite and ``>= minimum``."""
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{what} must have shape ({n},), got {arr.shape}")
    # fast path (every 2 s over a day): a finite sum and minimum mean every entry is fine
    if n == 0 or (math.isfinite(float(arr.sum())) and float(arr.min()) >= minimum):
        return arr
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise ValueError(f"{what} must be finite; non-finite at positions {bad}")
    if arr.size and float(arr.min()) < minimum:
        bad = np.flatnonzero(arr < minimum).tolist()
        raise ValueError(f"{what} must be >= {minimum:g}; below at positions {bad}")
    return arr


def checked_dg_net(net: Any, initial_pf: Mapping[str, float] | None) -> dict[str, float]:
    """Check the DGs of ``net`` (a copy the plant owns; modified) and the initial power factors.

    Every sgen needs a positive rating ``sn_mva`` (MVA); out-of-service sgens are dropped.

    Returns
    -------
    dict
        ``initial_pf`` as a plain dict (DG name -> absorbing pf in (0, 1]).

    Raises
    ------
    NetworkModelError
        For a missing or non-positive rating.
    KeyError
        For an unknown DG in ``initial_pf``.
    ValueError
        For a power factor outside (0, 1].
    """
    sg = net.sgen
    if "sn_mva" not in sg or sg.sn_mva.isna().any() or (sg.sn_mva <= 0).any():
        raise NetworkModelError("every sgen needs a positive rating sn_mva (MVA)")
    if not sg.in_service.all():
        net.sgen = sg[sg.in_service].copy()
    out = dict(initial_pf or {})
    for name, pf in out.items():
        check_pf(pf, name)
        if not (net.sgen.name == name).any():
            raise KeyError(f"unknown DG {name!r}; DGs: {list(net.sgen.name)}")
    return out


def _zip_factor(r: NDArray[np.float64], z: float, i: float, n: float) -> NDArray[np.float64]:
    """``z r^2 + i r + (1 - z - i) r^n`` (a load's share of its power at voltage ratio ``r``),
    leaving out the terms whose share is zero: the same value to the last bit (adding an exact
    zero), and this runs at every recorded sample."""
    e = 1 - z - i
    out = None
    for share, term in ((z, 2.0), (i, 1.0), (e, n)):
        if share:
            x = share * (r if term == 1.0 else r**term)
            out = x if out is None else out + x
    return np.zeros_like(r) if out is None else out


class EventHandling:
    """Event queue, validation and execution shared by the plants.

    The plant provides ``_t``, ``_events``, ``_failure``, ``_dg_pos``, ``_load_pos``,
    ``dg_names``, ``load_names``, the OLTC state of :meth:`PlantBase._attach_oltc` (``oltc_names``,
    ``_taps``, ``_tap_limits``), ``stats``, ``config``, ``_load_set``, ``_load_nominal``,
    ``_load_on``, ``_base``, ``apply()``, and the hooks below.

    Every OLTC is a mechanism of its own: one command at a time each (executed after
    ``PlantConfig.tap_operating_time_s``), its own end stops, its own jam
    (:class:`~mvmpc.plant.events.TapStuck` names it; without a name, the first OLTC).
    """

    def _init_run_state(self) -> None:
        """Time 0, no queued events, no pending or stuck tap, no failure."""
        self._failure: SimulationError | None = None
        self._t = 0.0
        self._events: list[Event] = []
        self._pending_taps: dict[str, tuple[float, int]] = {}
        self._stuck: set[str] = set()
        self.tap_operations = 0
        self.tap_operations_by_oltc: dict[str, int] = dict.fromkeys(self.oltc_names, 0)

    def _next_tap_time(self) -> float | None:
        """When the earliest pending tap operation completes (s), None if none is pending."""
        if not self._pending_taps:
            return None
        return min(t for t, _ in self._pending_taps.values())

    def _complete_taps(self) -> bool:
        """Execute the tap operations due by now; True if a tap position changed."""
        done = [n for n, (t, _) in self._pending_taps.items() if t <= self._t + 1e-12]
        for name in done:
            _, target = self._pending_taps.pop(name)
            self._taps[name] = target
            self.tap_operations += 1
            self.tap_operations_by_oltc[name] += 1
        return bool(done)

    def _loads_changed(self) -> None:  # pragma: no cover - provided by the plant
        raise NotImplementedError

    def _set_p_refs(self, p_mw: np.ndarray) -> None:  # pragma: no cover - by the plant
        raise NotImplementedError

    def set_exogenous(
        self,
        load_scale_p: ArrayLike | None = None,
        load_scale_q: ArrayLike | None = None,
        dg_p_mw: ArrayLike | None = None,
        *,
        load_p_mw: ArrayLike | None = None,
        load_q_mvar: ArrayLike | None = None,
    ) -> None:
        """Set every load's P and Q scale and every DG's active-power reference at once.

        The vectorised form of :class:`~mvmpc.plant.events.LoadScale` (with separate P and Q
        factors) and of ``apply(Setpoints(p_ref_mw=...))`` for dense exogenous profiles (a day
        of load and DG curves): effective immediately, held until the next call. The absolute
        form (``load_p_mw``, ``load_q_mvar``) is the vectorised
        :class:`~mvmpc.plant.events.LoadSet`, for profiles whose sign changes (a load's Q).

        Parameters
        ----------
        load_scale_p, load_scale_q : array_like, shape (n_loads,), optional
            Factors (>= 0, -) on each load's nominal P / Q, in ``load_names`` order. Nominal is the
            consumption at the initial power flow, at the initial voltage V0 (what ``LoadScale``
            scales); the plant's voltage dependence applies on top (``docs/modelling.md``). A
            disconnected load stays disconnected. None leaves that part unchanged.
        dg_p_mw : array_like, shape (n_dgs,), optional
            Active-power reference (MW, >= 0) of every DG, in ``dg_names`` order; each DG follows
            it with its own dynamics. None leaves the references unchanged.
        load_p_mw, load_q_mvar : array_like, shape (n_loads,), optional
            Each load's consumption at its initial voltage V0 (MW, Mvar; consumption positive,
            any sign allowed), in ``load_names`` order, instead of a scale (the voltage
            dependence applies on top, as for a scale). Not together with ``load_scale_p`` /
            ``load_scale_q`` respectively.

        Raises
        ------
        ValueError
            For a wrong shape, a non-finite or a negative entry (naming the argument and the
            positions), or a scale and an absolute value for the same part; nothing is changed
            then.
        """
        self._check_alive()
        nl, nd = len(self.load_names), len(self.dg_names)
        if (load_p_mw is None and load_q_mvar is None and isinstance(load_scale_p, np.ndarray)
                and isinstance(load_scale_q, np.ndarray) and load_scale_p.shape == (nl,)
                and load_scale_q.shape == (nl,) and load_scale_p.dtype == np.float64
                and load_scale_q.dtype == np.float64):
            # a day profile's every sample: both scales as arrays, checked and applied in one
            # compiled pass (-1: a bad value, which the checks below name)
            p = None if dg_p_mw is None else check_vector(dg_p_mw, nd, "dg_p_mw")
            code = _scaled_loads(self._load_nominal, load_scale_p, load_scale_q, self._load_set)
            if code >= 0:
                if code:  # a load profile is piecewise constant: unchanged samples cost nothing
                    self._loads_changed()
                if p is not None:
                    self._set_p_refs(p)
                return
        if (load_scale_p is not None and load_p_mw is not None) or (
                load_scale_q is not None and load_q_mvar is not None):
            raise ValueError("set_exogenous: give a load part either as a scale or as an "
                             "absolute value (load_p_mw / load_q_mvar), not both")
        sp = None if load_scale_p is None else check_vector(load_scale_p, nl, "load_scale_p")
        sq = None if load_scale_q is None else check_vector(load_scale_q, nl, "load_scale_q")
        ap = None if load_p_mw is None else check_vector(load_p_mw, nl, "load_p_mw",
                                                         minimum=-math.inf)
        aq = None if load_q_mvar is None else check_vector(load_q_mvar, nl, "load_q_mvar",
                                                           minimum=-math.inf)
        p = None if dg_p_mw is None else check_vector(dg_p_mw, nd, "dg_p_mw")
        if sp is not None or sq is not None or ap is not None or aq is not None:
            nom = self._load_nominal
            re_ = (nom.real * sp if sp is not None else ap / self._base if ap is not None
                   else self._load_set.real)
            im_ = (nom.imag * sq if sq is not None else aq / self._base if aq is not None
                   else self._load_set.imag)
            new = re_ + 1j * im_
            # a load profile is piecewise constant between samples: skip unchanged updates
            if not np.array_equal(new, self._load_set):
                self._load_set = new
                self._loads_changed()
        if p is not None:
            self._set_p_refs(p)

    def _set_online(self, i: int, online: bool) -> None:  # pragma: no cover - by the plant
        raise NotImplementedError

    def schedule(self, events: Iterable[Event]) -> None:
        """Queue timed events; ``advance`` executes each at its exact time."""
        for ev in events:
            if ev.t_s < self._t - 1e-12:
                raise ValueError(f"event at t = {ev.t_s} s is in the past (now {self._t} s)")
            self._validate_event(ev)
            self._events.append(ev)
        self._events.sort(key=lambda e: e.t_s)

    def _check_alive(self) -> None:
        if self._failure is not None:
            raise SimulationError(
                f"the simulation has failed earlier: {self._failure}", self._failure.t_s,
                self._failure.where,
            )

    def _dg(self, name: str) -> int:
        try:
            return self._dg_pos[name]
        except KeyError:
            raise KeyError(f"unknown DG {name!r}; DGs: {list(self.dg_names)}") from None

    def _load(self, name: str) -> int:
        try:
            return self._load_pos[name]
        except KeyError:
            raise KeyError(f"unknown load {name!r}; loads: {list(self.load_names)}") from None

    def _oltc(self, name: str | None) -> str:
        """The OLTC called ``name`` (None: the first); ValueError without one, KeyError for an
        unknown name."""
        if not self.oltc_names:
            raise ValueError("this network has no OLTC")
        if name is None:
            return self.oltc_names[0]
        if name not in self._taps:
            raise KeyError(f"unknown OLTC {name!r}; OLTCs: {list(self.oltc_names)}")
        return name

    def _command_tap(self, step: int, oltc: str | None = None) -> None:
        name = self._oltc(oltc)
        if name in self._stuck:
            self.stats.taps_refused += 1
            self.stats.taps_stuck += 1
            return
        target = self._taps[name] + step
        lo, hi = self._tap_limits[name]
        if name in self._pending_taps or not lo <= target <= hi:
            self.stats.taps_refused += 1
            return
        self._pending_taps[name] = (self._t + self.config.tap_operating_time_s, target)

    def _validate_event(self, ev: Event) -> None:
        if isinstance(ev, LoadScale | LoadSet | LoadDisconnect | LoadReconnect):
            self._load(ev.load)
        if isinstance(ev, DGPowerStep | DGReference | DGTrip | DGReconnect):
            self._dg(ev.dg)
        if isinstance(ev, LoadScale):
            check_finite(ev.factor, "factor")
            if ev.factor < 0:
                raise ValueError(f"load scale factor must be >= 0, got {ev.factor}")
        if isinstance(ev, DGReference):
            if (ev.pf is None) == (ev.q_mvar is None):
                raise ValueError("DGReference needs exactly one of pf, q_mvar")
            if ev.pf is not None:
                check_pf(ev.pf, ev.dg)
        if isinstance(ev, TapCommand | TapStuck | TapFreed):
            if not self.oltc_names:
                raise ValueError("tap command on a network without OLTC")
            self._oltc(ev.oltc)

    def _execute(self, ev: Event) -> None:
        if isinstance(ev, LoadScale):
            i = self._load(ev.load)
            self._load_set[i] = self._load_nominal[i] * ev.factor
            self._loads_changed()
        elif isinstance(ev, LoadSet):
            i = self._load(ev.load)
            self._load_set[i] = complex(ev.p_mw, ev.q_mvar) / self._base
            self._loads_changed()
        elif isinstance(ev, LoadDisconnect | LoadReconnect):
            self._load_on[self._load(ev.load)] = isinstance(ev, LoadReconnect)
            self._loads_changed()
        elif isinstance(ev, DGPowerStep):
            self.apply(Setpoints(p_ref_mw={ev.dg: ev.p_mw}))
        elif isinstance(ev, DGReference):
            if ev.pf is not None:
                self.apply(Setpoints(pf_ref={ev.dg: ev.pf}))
            else:
                self.apply(Setpoints(q_ref_mvar={ev.dg: float(ev.q_mvar)}))
        elif isinstance(ev, TapCommand):
            self._command_tap(ev.step, ev.oltc)
        elif isinstance(ev, TapStuck):
            name = self._oltc(ev.oltc)
            self._stuck.add(name)
            self._pending_taps.pop(name, None)  # the operation under way is not completed
        elif isinstance(ev, TapFreed):
            self._stuck.discard(self._oltc(ev.oltc))
        elif isinstance(ev, DGTrip | DGReconnect):
            self._set_online(self._dg(ev.dg), isinstance(ev, DGReconnect))
        else:  # pragma: no cover - all Event subclasses are handled above
            raise TypeError(f"unknown event {ev!r}")


class PlantBase(EventHandling):
    """The public interface both plants share, over per-plant state hooks (see the module doc).

    Attributes a plant sets: ``bus_names``, ``dg_names``, ``sn_mva`` (MVA per DG), ``config``
    (:class:`~mvmpc.plant.devices.PlantConfig`), ``_t`` (s), ``_tap``, ``_bus_pos``, ``_base``
    (MVA), ``_load_bus``, ``_load_v0``, ``_load_on``, ``_load_set`` (system p.u.).
    """

    def __deepcopy__(self, memo: dict) -> PlantBase:
        """An independent plant in the same state (identification starts every experiment from
        a copy of one plant; the studies copy a plant to try what-ifs).

        What the plant never modifies is shared, not copied: the pandapower net (only read,
        to build the arrays of a new tap on a copy of its own), whatever :meth:`_shared_on_copy`
        names, and every read-only numpy array among its attributes (tuples, lists, dicts and
        dataclasses searched): a copy of one would be writable, and numba compiles its kernels
        once more for a writable argument where they had a read-only one. Every state and
        parameter array is copied.
        """
        for obj in (self._net, *self._shared_on_copy()):
            memo[id(obj)] = obj
        stack: list[Any] = list(self.__dict__.values())
        seen: set[int] = set()
        while stack:
            value = stack.pop()
            if id(value) in seen:
                continue
            seen.add(id(value))
            if isinstance(value, np.ndarray):
                if not value.flags.writeable:
                    memo[id(value)] = value
            elif isinstance(value, tuple | list):
                stack.extend(value)
            elif isinstance(value, dict):
                stack.extend(value.values())
            elif dataclasses.is_dataclass(value) and not isinstance(value, type):
                stack.extend(getattr(value, f.name) for f in dataclasses.fields(value))
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        for key, value in self.__dict__.items():
            setattr(new, key, copy.deepcopy(value, memo))
        return new

    def _shared_on_copy(self) -> tuple[Any, ...]:
        """Objects a copy of this plant shares (read-only by construction); none here."""
        return ()

    #: The buses of the last :meth:`measure` and their positions (the same buses every sample).
    _measured_at: tuple[tuple[str, ...], NDArray[np.intp]] | None = None

    def _index_network(self, arr: Any) -> None:
        """Names, name -> position maps, system base (MVA) and DG ratings (MVA) from the network
        arrays (:class:`~mvmpc.network.arrays.NetworkArrays`) of the initial tap.

        Raises
        ------
        NetworkModelError
            For duplicate load or sgen names, or a load or DG at the external-grid bus.
        """
        self.bus_names = arr.bus_names
        self.dg_names = arr.sgen_names
        self.load_names = arr.load_names
        self._bus_pos = {n: i for i, n in enumerate(arr.bus_names)}
        self._dg_pos = {n: i for i, n in enumerate(arr.sgen_names)}
        self._load_pos = {n: i for i, n in enumerate(arr.load_names)}
        if len(self._load_pos) != len(arr.load_names) or len(self._dg_pos) != len(arr.sgen_names):
            raise NetworkModelError("load and sgen names must be unique")
        if set(np.asarray(arr.slacks).tolist()) & (set(arr.sgen_bus.tolist())
                                                   | set(arr.load_bus.tolist())):
            raise NetworkModelError("loads or DGs at the external-grid bus are not supported")
        self._base = arr.base_mva
        self.sn_mva = arr.sgen_sn_mva.astype(float)

    def _attach_oltc(self, net: Any, oltc: str | Sequence[str] | None) -> None:
        """Find the tap-changing transformers and set ``oltc_names``, their trafo indices
        ``_oltc_idxs``, end stops ``_tap_limits`` and present positions ``_taps``.

        ``oltc`` is one transformer name, several, or None: then the transformers
        :func:`mvmpc.network.benchmark.oltc_names` marks in the net (the one named
        :data:`~mvmpc.network.benchmark.OLTC_NAME`, or those flagged for several substations).
        The first OLTC is the one ``tap_pos``, ``tap_min``, ``tap_max``,
        ``Setpoints.tap_step`` and unnamed tap events refer to.

        Raises
        ------
        KeyError
            If a name matches no transformer, or more than one.
        """
        if oltc is None:
            names = tuple(oltc_names(net))
        elif isinstance(oltc, str):
            names = (oltc,)
        else:
            names = tuple(oltc)
        if len(set(names)) != len(names):
            raise KeyError(f"OLTC names repeat: {list(names)}")
        self.oltc_names: tuple[str, ...] = names
        self._oltc_idxs: dict[str, int] = {}
        self._tap_limits: dict[str, tuple[int, int]] = {}
        self._taps: dict[str, int] = {}
        for name in names:
            hit = net.trafo.index[net.trafo.name == name]
            if len(hit) != 1:
                raise KeyError(f"OLTC transformer {name!r} not found (or not unique)")
            idx = int(hit[0])
            tr = net.trafo.loc[idx]
            self._oltc_idxs[name] = idx
            self._tap_limits[name] = (int(tr.tap_min), int(tr.tap_max))
            self._taps[name] = int(tr.tap_pos)

    @property
    def _oltc_idx(self) -> int | None:
        """Transformer index of the first OLTC (None without one)."""
        return self._oltc_idxs[self.oltc_names[0]] if self.oltc_names else None

    @property
    def _tap(self) -> int:
        """Position of the first OLTC (0 without one)."""
        return self._taps[self.oltc_names[0]] if self.oltc_names else 0

    @property
    def tap_min(self) -> int:
        """Lower end stop of the first OLTC (0 without one)."""
        return self._tap_limits[self.oltc_names[0]][0] if self.oltc_names else 0

    @property
    def tap_max(self) -> int:
        """Upper end stop of the first OLTC (0 without one)."""
        return self._tap_limits[self.oltc_names[0]][1] if self.oltc_names else 0

    @property
    def tap_ranges(self) -> dict[str, tuple[int, int]]:
        """End stops ``(tap_min, tap_max)`` of every OLTC, by name."""
        return dict(self._tap_limits)

    def _tap_key(self) -> tuple[int, ...]:
        """Every OLTC's position, in ``oltc_names`` order (the key of per-tap network data)."""
        return tuple(self._taps[n] for n in self.oltc_names)

    def _net_at_taps(self, key: tuple[int, ...]) -> Any:
        """The plant's net with the OLTCs at the positions ``key`` (a copy if any differs)."""
        net = self._net
        if any(net.trafo.at[self._oltc_idxs[n], "tap_pos"] != t
               for n, t in zip(self.oltc_names, key, strict=True)):
            net = copy_net(net)
            for n, t in zip(self.oltc_names, key, strict=True):
                net.trafo.loc[self._oltc_idxs[n], "tap_pos"] = t
        return net

    # ------------------------------------------------------------------ hooks
    def _bus_voltages(self) -> NDArray[np.complex128]:  # pragma: no cover - by the plant
        """Complex bus voltages (p.u.) now, in ``bus_names`` order."""
        raise NotImplementedError

    def _dg_output_mw(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Terminal P (MW) and Q (Mvar, + injected) of every DG now."""  # pragma: no cover
        raise NotImplementedError

    def _dg_refs(self) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64],
                                NDArray[np.float64]]:  # pragma: no cover - by the plant
        """P references (MW), pf-mode flags, tan φ of the pf references, Q references (Mvar)."""
        raise NotImplementedError

    def _set_dg_pf(self, i: int, k: float) -> None:  # pragma: no cover - by the plant
        """DG ``i`` to pf mode with ``k = tan(acos pf)`` (absorbing)."""
        raise NotImplementedError

    def _set_dg_q(self, i: int, q_mvar: float) -> None:  # pragma: no cover - by the plant
        """DG ``i`` to Q mode with reference ``q_mvar`` (Mvar, + injected)."""
        raise NotImplementedError

    def _set_dg_p(self, i: int, p_mw: float) -> None:  # pragma: no cover - by the plant
        """Active-power reference of DG ``i`` (MW)."""
        raise NotImplementedError

    def _refs_changed(self) -> None:
        """Called once after :meth:`apply` changed references."""

    def _grid_powers_at(self, v: NDArray[np.complex128]
                        ) -> NDArray[np.complex128]:  # pragma: no cover - by the plant
        """Complex power (MW + j Mvar) each external grid injects at bus voltages ``v``
        (``ext_grid`` order)."""
        raise NotImplementedError

    def _grid_power_at(self, v: NDArray[np.complex128]) -> complex:
        """Complex power (MW + j Mvar) the external grids inject at bus voltages ``v`` (their
        sum on a net with several substations)."""
        return complex(np.sum(self._grid_powers_at(v)))

    def grid_powers(self) -> NDArray[np.complex128]:
        """Complex power (MW + j Mvar) each external grid injects now (``ext_grid`` order)."""
        return self._grid_powers_at(self._bus_voltages())

    def grid_power(self) -> complex:
        """Complex power (MW + j Mvar) the external grids inject into the network now (their
        sum on a net with several substations)."""
        return self._grid_power_at(self._bus_voltages())

    # ------------------------------------------------------------------ public API
    @property
    def t_s(self) -> float:
        """Current simulation time (s)."""
        return self._t

    @property
    def tap_pos(self) -> int:
        """Current position of the (first) OLTC; 0 without one."""
        return self._tap

    @property
    def tap_positions(self) -> dict[str, int]:
        """Current position of every OLTC, by name (empty without OLTC)."""
        return dict(self._taps)

    def measure(self, buses: Sequence[str] | None = None) -> Measurement:
        """Voltages at ``buses`` (all buses by default), DG P and Q, tap and time.

        Raises
        ------
        KeyError
            For an unknown bus name.
        """
        v = self._bus_voltages()
        names = self.bus_names if buses is None else tuple(buses)
        cached = self._measured_at
        if cached is not None and cached[0] == names:  # the same buses every sample
            idx = cached[1]
        else:
            try:
                idx = np.array([self._bus_pos[b] for b in names], dtype=np.intp)
            except KeyError as exc:
                raise KeyError(f"unknown bus {exc.args[0]!r}") from None
            self._measured_at = (names, idx)
        p, q = self._dg_output_mw()
        return Measurement(
            t_s=self._t, bus_names=tuple(names), vm_pu=np.abs(v[idx]),
            dg_names=self.dg_names, p_mw=p, q_mvar=q, tap_pos=self._tap,
            tap_positions=dict(self._taps),
        )

    def losses_mw(self) -> float:
        """Active losses of lines and transformers (MW): grid + DG injection - load consumption
        (one compiled pass, :func:`losses_kernel`: recorded at every sample)."""
        v = self._bus_voltages()  # once
        p_dg, _ = self._dg_output_mw()
        slacks, ptr, idx, val = self._slack_rows_at()
        lm = self.config.load_model
        return float(losses_kernel(v, self._load_bus, self._load_v0, self._load_on,
                                   self._load_set, float(lm.z_p), float(lm.i_p), float(lm.n_p),
                                   float(p_dg.sum()), slacks, ptr, idx, val, float(self._base)))

    def _slack_rows_at(self) -> tuple[NDArray[np.int64], NDArray[np.int32], NDArray[np.int32],
                                      NDArray[np.complex128]]:  # pragma: no cover - by the plant
        """The slack buses and their rows of ``Ybus`` at the present tap positions, compressed
        rows ``(slacks, indptr, indices, data)``: what :meth:`losses_mw` sums."""
        raise NotImplementedError

    def load_power(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Present consumption (P in MW, Q in Mvar) of every load, in ``load_names`` order."""
        return self._load_power_at(self._bus_voltages())

    def _load_power_at(self, v: NDArray[np.complex128]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        vm = np.abs(v[self._load_bus])
        lm = self.config.load_model
        r = vm / self._load_v0
        s0 = np.where(self._load_on, self._load_set, 0.0) * self._base
        fp = _zip_factor(r, lm.z_p, lm.i_p, lm.n_p)
        fq = _zip_factor(r, lm.z_q, lm.i_q, lm.n_q)
        return s0.real * fp, s0.imag * fq

    def references(self) -> dict[str, dict[str, float]]:
        """Current references per DG: ``p_ref_mw``, and ``pf_ref`` or ``q_ref_mvar``."""
        p_ref, pf_mode, k, q_ref = self._dg_refs()
        out = {}
        for i, name in enumerate(self.dg_names):
            r = {"p_ref_mw": float(p_ref[i])}
            if pf_mode[i]:
                r["pf_ref"] = float(math.cos(math.atan(k[i])))
            else:
                r["q_ref_mvar"] = float(q_ref[i])
            out[name] = r
        return out

    def pf_references(self) -> NDArray[np.float64]:
        """Power-factor reference of each DG (``dg_names`` order); NaN for DGs in Q mode."""
        _, pf_mode, k, _ = self._dg_refs()
        return np.where(pf_mode, 1.0 / np.sqrt(1.0 + k * k), np.nan)

    def apply(self, setpoints: Setpoints) -> None:
        """Send references (zero-order hold until the next call).

        Raises
        ------
        KeyError
            For an unknown DG.
        ValueError
            For a non-finite value or a power factor outside (0, 1].
        """
        # everything is checked before anything changes: a refused call leaves the plant as it
        # was (a partial update would also bypass _refs_changed)
        pf_i = [(self._dg(name), kpf(check_pf(pf, name)))
                for name, pf in setpoints.pf_ref.items()]
        q_i = [(self._dg(name), check_finite(q, f"q_ref_mvar[{name}]"))
               for name, q in setpoints.q_ref_mvar.items()]
        p_i = [(self._dg(name), check_finite(p, f"p_ref_mw[{name}]"))
               for name, p in setpoints.p_ref_mw.items()]
        for (_, p), name in zip(p_i, setpoints.p_ref_mw, strict=True):
            if p < 0:
                raise ValueError(f"p_ref_mw[{name}] must be >= 0 MW, got {p}")
        for name in setpoints.tap_steps:
            self._oltc(name)  # an unknown OLTC raises before anything is commanded
        if setpoints.tap_step:
            self._oltc(None)  # no OLTC: raises before anything is commanded
        for i, k in pf_i:
            self._set_dg_pf(i, k)
        for i, q in q_i:
            self._set_dg_q(i, q)
        for i, p in p_i:
            self._set_dg_p(i, p)
        if setpoints.tap_step:
            self._command_tap(int(setpoints.tap_step))
        for name, step in setpoints.tap_steps.items():
            if step:
                self._command_tap(int(step), name)
        self._refs_changed()
