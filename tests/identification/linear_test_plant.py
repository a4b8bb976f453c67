"""A known discrete-time linear MIMO plant implementing ``mvmpc.identification.PlantLike``.

Voltages respond to the pf-reference deviations of the manipulated DGs and to the **measured** P/Q
deviations of the disturbance DGs through stable first- and second-order paths sampled at T:

    x(k+1) = A x(k) + B [u(k); d(k)],   y(k) = v0 + C x(k)

where ``u(k)`` is the pf reference applied at sample k (after measuring) and ``d(k)`` the P/Q
measured at sample k (interleaved ``p, q`` per DG). So the true impulse response is exactly
``C A^(i-1) B``. The disturbance DGs have first-order actuators, and stepping P also kicks Q
transiently, so ``d`` is not an ideal step of the reference:

    p(k+1) = a_p p(k) + (1 - a_p) p_ref(k)
    q(k+1) = a_q q(k) + (1 - a_q) q_ref(k) + kappa (p_ref(k) - p(k))
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mvmpc.signals import Measurement, Setpoints


@dataclass(frozen=True)
class LinearSystem:
    """Parameters of a :class:`LinearTestPlant`."""

    buses: tuple[str, ...]
    manipulated_dgs: tuple[str, ...]
    disturbance_dgs: tuple[str, ...]
    sampling_time_s: float
    a: NDArray[np.float64]
    b: NDArray[np.float64]  # (n_x, nu + 2 * ndg), columns u then (p, q) per disturbance DG
    c: NDArray[np.float64]
    v0: NDArray[np.float64]
    p_manip: NDArray[np.float64]
    p0: NDArray[np.float64]
    q0: NDArray[np.float64]
    rating_mva: NDArray[np.float64]
    a_p: float = 0.5
    a_q: float = 0.3
    kappa: float = 0.2
    pf0: float = 1.0
    t0_s: float = 0.0

    @property
    def nu(self) -> int:
        return len(self.manipulated_dgs)

    def impulse_response(self, m: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Analytic ``g_i = C A^(i-1) B_u`` and ``gamma_i = C A^(i-1) B_d``, i = 1..m."""
        coeffs = np.empty((m, self.c.shape[0], self.b.shape[1]))
        ak_b = self.b.copy()
        for i in range(m):
            coeffs[i] = self.c @ ak_b
            ak_b = self.a @ ak_b
        return coeffs[:, :, : self.nu], coeffs[:, :, self.nu :]


def random_system(
    seed: int = 0,
    ny: int = 3,
    nu: int = 2,
    ndg: int = 2,
    sampling_time_s: float = 2.0,
    t0_s: float = 0.0,
    max_pole: float = 0.7,
) -> LinearSystem:
    """A seeded random stable system: one first- or second-order path per (output, channel)."""
    rng = np.random.default_rng(seed)
    n_ch = nu + 2 * ndg
    # Typical magnitudes: p.u. per unit pf, per MW, per Mvar (all positive: absorbing lowers V).
    dc_scale = np.array([0.05] * nu + [0.004, 0.01] * ndg)
    blocks_a, cols_b, rows_c = [], [], []
    for o in range(ny):
        for ch in range(n_ch):
            dc = dc_scale[ch] * rng.uniform(0.3, 1.0)
            if rng.random() < 0.5:
                pole = rng.uniform(0.2, max_pole)
                blocks_a.append(np.array([[pole]]))
                cols_b.append((ch, np.array([dc * (1 - pole)])))
                rows_c.append((o, np.array([1.0])))
            else:
                r, th = rng.uniform(0.4, max_pole), rng.uniform(0.3, 1.0)
                a2 = r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
                c2 = np.array([1.0, 0.5])
                # scale b so the DC gain c2 (I - a2)^-1 b equals dc
                b_dir = np.array([1.0, 0.0])
                gain = c2 @ np.linalg.solve(np.eye(2) - a2, b_dir)
                blocks_a.append(a2)
                cols_b.append((ch, b_dir * dc / gain))
                rows_c.append((o, c2))
    n_x = sum(blk.shape[0] for blk in blocks_a)
    a = np.zeros((n_x, n_x))
    b = np.zeros((n_x, n_ch))
    c = np.zeros((ny, n_x))
    i = 0
    for blk, (ch, bcol), (o, crow) in zip(blocks_a, cols_b, rows_c, strict=True):
        n = blk.shape[0]
        a[i : i + n, i : i + n] = blk
        b[i : i + n, ch] = bcol
        c[o, i : i + n] = crow
        i += n
    return LinearSystem(
        buses=tuple(f"N{10 + o:02d}" for o in range(ny)),
        manipulated_dgs=tuple(f"DG{4 + j}" for j in range(nu)),
        disturbance_dgs=tuple(f"DG{1 + j}" for j in range(ndg)),
        sampling_time_s=sampling_time_s,
        a=a,
        b=b,
        c=c,
        v0=1.0 + rng.uniform(-0.03, 0.03, ny),
        p_manip=rng.uniform(1.0, 3.0, nu),
        p0=rng.uniform(1.5, 3.0, ndg),
        q0=np.zeros(ndg),
        rating_mva=np.full(ndg, 5.0),
        t0_s=t0_s,
    )


class LinearTestPlant:
    """Test double for the plant protocol; see the module docstring."""

    def __init__(self, system: LinearSystem) -> None:
        self.sys = system
        self._t = float(system.t0_s)
        self._x = np.zeros(system.a.shape[0])
        self._pf = np.full(system.nu, system.pf0)
        self._p = system.p0.astype(float).copy()
        self._q = system.q0.astype(float).copy()
        self._p_ref = self._p.copy()
        self._q_ref = self._q.copy()
        self._manip = {n: i for i, n in enumerate(system.manipulated_dgs)}
        self._dist = {n: i for i, n in enumerate(system.disturbance_dgs)}
        self._bus = {n: i for i, n in enumerate(system.buses)}
        self.dg_names = system.disturbance_dgs + system.manipulated_dgs
        self.n_apply = 0

    @property
    def t_s(self) -> float:
        return self._t

    def measure(self, buses: Sequence[str]) -> Measurement:
        idx = [self._bus[b] for b in buses]
        vm = self.sys.v0 + self.sys.c @ self._x
        pf = self._pf
        q_manip = -self.sys.p_manip * np.sqrt(1.0 - pf * pf) / pf
        return Measurement(
            t_s=self._t,
            bus_names=tuple(buses),
            vm_pu=vm[idx],
            dg_names=self.dg_names,
            p_mw=np.concatenate([self._p, self.sys.p_manip]),
            q_mvar=np.concatenate([self._q, q_manip]),
            tap_pos=0,
        )

    def apply(self, setpoints: Setpoints) -> None:
        self.n_apply += 1
        for dg, pf in setpoints.pf_ref.items():
            if not 0.0 < pf <= 1.0:
                raise ValueError(f"pf reference {pf} out of (0, 1]")
            self._pf[self._manip[dg]] = pf
        for dg, q in setpoints.q_ref_mvar.items():
            self._q_ref[self._dist[dg]] = q
        for dg, p in getattr(setpoints, "p_ref_mw", {}).items():
            self.set_p_ref(dg, p)

    def set_p_ref(self, dg: str, p_mw: float) -> None:
        self._p_ref[self._dist[dg]] = p_mw

    def advance(self, t_s: float) -> None:
        big_t = self.sys.sampling_time_s
        n_float = (t_s - self._t) / big_t
        n = round(n_float)
        if n < 0 or abs(n_float - n) > 1e-9:
            raise ValueError(f"advance({t_s}) from {self._t}: not a forward multiple of T={big_t}")
        s = self.sys
        for _ in range(n):
            d = np.empty(2 * len(self._p))
            d[0::2] = self._p - s.p0
            d[1::2] = self._q - s.q0
            w = np.concatenate([self._pf - s.pf0, d])
            self._x = s.a @ self._x + s.b @ w
            p_next = s.a_p * self._p + (1 - s.a_p) * self._p_ref
            kick = s.kappa * (self._p_ref - self._p)
            self._q = s.a_q * self._q + (1 - s.a_q) * self._q_ref + kick
            self._p = p_next
        self._t = float(t_s)


def hook_set_p_ref(plant: LinearTestPlant, dg: str, p_mw: float) -> None:
    """The ``set_p_ref`` hook for :class:`~mvmpc.identification.IdentificationConfig`."""
    plant.set_p_ref(dg, p_mw)
