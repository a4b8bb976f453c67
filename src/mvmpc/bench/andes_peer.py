"""ANDES 2.0 as an independent dynamic peer of mvmpc's RMS simulator (peer check, speed baseline).

ANDES is an optional test extra (``andes==2.0.0``): it is imported lazily, inside the functions.

Conversion (:func:`andes_system_from_net`)
==========================================
The ANDES case is built element by element from pandapower's own branch model, so that the
admittance matrices agree to rounding (tested, from the admittances in ANDES' Line equations):

* ``pp.runpp`` is run on a copy of the net and every row of ``net._ppc["branch"]`` (lines as π
  sections, transformers with pandapower's series impedance, magnetising branch and tap ratio,
  incl. the OLTC at its ``tap_pos``; MATPOWER convention: ratio ``tap : 1`` on the from/HV side) is
  added as an ANDES ``Line`` with ``r, x, b, g, tap, phi`` already in per unit on the system base
  (``Sn = net.sn_mva``, ``Vn1/Vn2`` = bus nominal voltages, so ANDES applies no base conversion).
  ANDES' ``Line`` equations use the same convention (from-side shunt and series divided by tap²)
  but add 1e-8 to r and x (``yhk``); the converter subtracts it (``build_ybus`` lacks the 1e-8).
* System base ``System.mva = net.sn_mva`` (1 MVA for the benchmark) and ``System.freq = 50``;
  every dynamic device gets ``fn = 50``.
* ext_grid → ANDES ``Slack`` (``v0 = vm_pu``, ``a0 = va_degree``) *without* a dynamic machine: a
  static generator with no ``SynGen`` attached keeps its equations in the time domain, so the slack
  is an ideal infinite bus (fixed voltage phasor) during TDS. All angles are therefore relative to
  the external grid and no reference-frame correction is needed.
* sgen → ANDES ``PV`` (``p0 = p_mw·scaling``, ``qmin = qmax = q_mvar·scaling`` and
  ``PV.pv2pq = 1``: in the power flow it is converted to a PQ injection at exactly that Q) plus the
  dynamic machine (``GENCLS`` or ``GENROU``) linked to it with ``Sn = sgen.sn_mva``. In TDS the
  machine replaces the ``PV``.
* load → ANDES ``PQ`` with constant power in the power flow (``PQ.pq2z = 0``: no switch to
  impedance outside [vmin, vmax]); before TDS ANDES converts it at the power-flow voltage ``v0``:
  ``load_model="Z"`` (default): ``P = Req·v², Req = P0/v0²`` (same for Q), "I": ``P = P0·v/v0``,
  "P": constant power.
* ``load_power`` chooses the P0/Q0 put into the PQ devices (see :func:`reference_pf`):
  ``"nominal"`` → ``p_mw·scaling`` (ANDES' power flow ≡ pandapower ``runpp`` with all loads at
  constant power), ``"zip"`` → the loads' consumption at the true operating point of the net's own
  ZIP coefficients.

  The benchmark net's loads are constant power (ZIP percentages 0), so both coincide there.
  pandapower 3.5.6 applies a bus' ZIP fractions to the *net* bus demand ``Σload − Σsgen``
  (``build_bus.py``/``makeSbus.py``), which makes an sgen at a bus with a const-I/Z load voltage
  dependent (6e-3 p.u. error when the benchmark had const-I loads); ``"zip"`` therefore iterates
  constant-power ``runpp`` with ``P = P_nom(c_p + c_i V + c_z V²)`` to a fixed point instead.

GENCLS: the exact equations ANDES 2.0 integrates (andes/models/synchronous/{genbase,gencls}.py)
==============================================================================================
Per unit on the machine base (``Sn`` = sgen ``sn_mva``, ``Vn`` = 20 kV; ANDES converts ``M, D``
(``power=True``) by ``Sn/Sb`` and ``xd1, ra`` (``z=True``) by ``Sb/Sn`` to the system base, which
leaves the equations below unchanged when written on the machine base)::

    dδ/dt       = ω_b (ω − 1),                  ω_b = 2π·fn = 2π·50 rad/s, δ in rad
    M dω/dt     = τm − τe − D (ω − 1),          M = 2H = 3.0 s, D = 2.0 (p.u. torque / p.u. speed)
    τm          = tm0                           (constant: no governor in the peer case)
    τe          = ψd·Iq − ψq·Id = Pe + ra(Id² + Iq²)       (no division by ω: torque ≡ power)
    vd = V sin(δ − θ),   vq = V cos(δ − θ)      (θ = terminal bus angle; δ is the q-axis angle)
    ψd = vq + ra·Iq,     ψq = −(vd + ra·Id)     (stator transients and ω in the stator neglected)
    0  = ψd + x'd·Id − vf   →   vq + ra·Iq + x'd·Id = vf
    0  = ψq + x'd·Iq        →   vd + ra·Id = x'd·Iq
    Pe = vd·Id + vq·Iq,   Qe = vq·Id − vd·Iq    (injected into the bus)

i.e. a constant EMF ``E' = vf`` (constant, = vf0) at angle δ behind ``ra + j·x'd``:
``E'·e^{jδ} = V·e^{jθ} + (ra + j x'd)·I``. Initialisation: ``E0 = V0 + (ra + j x'd)·I0`` with
``I0 = conj((P0 + jQ0)/V0)``, ``δ0 = arg E0``, ``vf0 = |E0|``, ``tm0 = P0 + ra|I0|²`` (so
``ω0 = 1`` and the state derivatives are zero). With ``ra = 0``: ``τe = Pe``, so the swing
equation is ``2H dω/dt = Pm − Pe − D(ω − 1)`` with P in p.u. of the machine rating; ``D``
multiplies the *speed deviation in p.u.* (not rad/s) and there is no speed dependence in τe or τm.
``δ`` is absolute w.r.t. the synchronous frame fixed by the slack (angle 0). Integration: implicit
trapezoidal rule, fixed step, Newton on the full DAE (states and network solved simultaneously).
The test ``test_gencls_equations_as_documented`` checks these equations on ANDES' output to 1e-9.

GENROU (Experiment-1 speed baseline) uses ``[sync5]``: ``ra, xd, xq, xd1 = X'd,
xd2 = xq2 = X''d, Td10 = T'd0, Td20 = T''d0, Tq20 = T''q0``; ANDES' GENROU needs a q-axis
transient winding, which the 5th-order data lack: ``xq1 = xq`` (its EMF ``e'd`` then stays 0) and
``Tq10 = 1 s`` (irrelevant); ``xl = 0.15`` (< X''d, required); no saturation (``S10 = 0, S12 = 1``).
Exciter ``SEXS`` with ANDES' default gains (K = 20, TA/TB = 0.4, TB = 5 s, TE = 1 s) and the
``[avr]`` field limits 0…4 p.u.; it regulates the terminal *voltage* (no ANDES exciter tracks Q).

Events
======
* Load step: ``Alter`` devices at ``t`` multiplying the TDS constants ``PQ.Req`` and ``PQ.Xeq``
  (the constant-impedance parts; altering ``p0/q0`` would have no effect in TDS). ANDES adds the
  times ``t − 1e-4, t, t + 1e-4`` to its step grid, applies the change at ``t`` and takes a 1e-4-s
  step with it, so the stored sample at ``t`` is pre-event and the one at ``t + 1e-4`` post-event;
  the grid after the event is shifted by 1e-4 s (interpolate to compare on a uniform grid). With
  ``load_model="I"/"P"/"IZ"`` the factor goes to ``Ipeq, Iqeq`` / ``Ppf, Qpf`` / ``Ipeq, Xeq``.
* DG active-power step (Experiment 1): each GENROU gets a ``TGOV1N`` governor used as the
  ``[prime_mover]`` first-order lag (``T1 = t_s = 1 s``, ``T2 = T3`` so the lead-lag is unity,
  ``Dt = 0``, droop ``R = 1e4`` p.u. i.e. no speed feedback, valve limits 0…2 p.u.). The step is an
  ``Alter`` of the governor's power reference constant ``pref0`` by ``+ (P_target − P_0)/Sb``;
  ``τm`` then follows with the 1-s lag (Pe settles at the target up to the change of the stator
  losses ra·I², < 0.01 MW). Without a governor one would alter ``GENROU.tm0`` (an ideal step).
"""

from __future__ import annotations

import copy
import importlib.resources
import logging
import time
import tomllib
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

__all__ = [
    "EXPERIMENT1_EVENTS",
    "andes_system_from_net",
    "machine_data",
    "reference_pf",
    "run_andes_load_step",
    "time_andes_experiment1",
]

log = logging.getLogger(__name__)

#: Table 1 of the paper: (time s, kind, element name, value). For loads the value is the factor on
#: the nominal P and Q; for DGs the final active power in MW.
EXPERIMENT1_EVENTS: tuple[tuple[float, str, str, float], ...] = (
    (20.0, "load", "N32.2", 1.5),
    (100.0, "dg", "DG2", 1.75),
    (150.0, "load", "N08", 2.0),
    (200.0, "dg", "DG5", 3.75),
    (300.0, "load", "N16", 0.5),
    (600.0, "dg", "DG8", 3.0),
)

# ANDES PQ conversion weights before TDS: (p2p, p2i, p2z, q2q, q2i, q2z).
_LOAD_CONFIG = {
    "Z": (0.0, 0.0, 1.0, 0.0, 0.0, 1.0),
    "I": (0.0, 1.0, 0.0, 0.0, 1.0, 0.0),
    "P": (1.0, 0.0, 0.0, 1.0, 0.0, 0.0),
    "IZ": (0.0, 1.0, 0.0, 0.0, 0.0, 1.0),  # P constant current, Q constant impedance
}
# ANDES' Line equations use 1/((r + 1e-8) + j(x + 1e-8)) (andes/models/line/line.py, ``yhk``): on a
# 1 MVA base that is a 1e-5 relative error on MV cables, 4e-7 p.u. in voltage. It is compensated.
_LINE_EPS = 1e-8
_LOAD_ALTER_SRC = {
    "Z": ("Req", "Xeq"),
    "I": ("Ipeq", "Iqeq"),
    "P": ("Ppf", "Qpf"),
    "IZ": ("Ipeq", "Xeq"),
}


def _quiet_andes() -> None:
    logging.getLogger("andes").setLevel(logging.WARNING)


def machine_data() -> dict[str, dict[str, float]]:
    """The tables of ``mvmpc/plant/data/machines.toml``."""
    text = importlib.resources.files("mvmpc.plant").joinpath("data/machines.toml").read_text()
    return tomllib.loads(text)


def _machine_params(machine: str) -> dict[str, float]:
    """ANDES parameters (machine base) from machines.toml."""
    data = machine_data()
    if machine == "GENCLS":
        s = data["sync2"]
        return {"xd1": s["xd_t"], "M": 2.0 * s["h_s"], "D": s["d_pu"], "ra": 0.0}
    if machine == "GENROU":
        s = data["sync5"]
        return {
            "ra": s["ra"],
            "xd": s["xd"],
            "xq": s["xq"],
            "xd1": s["xd_t"],
            "xq1": s["xq"],
            "xd2": s["xd_st"],
            "xq2": s["xd_st"],
            "xl": 0.15,
            "Td10": s["td0_t"],
            "Tq10": 1.0,
            "Td20": s["td0_st"],
            "Tq20": s["tq0_st"],
            "M": 2.0 * s["h_s"],
            "D": s["d_pu"],
            "S10": 0.0,  # no saturation (ANDES: S10 = 0 and S12 = 1 give SAT_B = 0)
            "S12": 1.0,
        }
    raise ValueError(f"unknown machine model {machine!r}")


def _load_zip(net) -> tuple[np.ndarray, ...]:
    ld = net.load
    ci_p = ld["const_i_p_percent"].to_numpy(float) / 100.0
    cz_p = ld["const_z_p_percent"].to_numpy(float) / 100.0
    ci_q = ld["const_i_q_percent"].to_numpy(float) / 100.0
    cz_q = ld["const_z_q_percent"].to_numpy(float) / 100.0
    return ci_p, cz_p, ci_q, cz_q


def reference_pf(
    net,
    load_power: Literal["nominal", "zip"] = "nominal",
    *,
    tol_pu: float = 1e-13,
    max_iter: int = 100,
):
    """The pandapower power flow that ANDES' power flow reproduces (a solved copy of ``net``).

    All loads are constant power (ZIP percentages zeroed) at ``p_mw·scaling`` ("nominal") or at
    the consumption of the net's ZIP loads at their own operating point ("zip", a fixed point of
    constant-power ``runpp``; the module docstring says why not ZIP ``runpp``). The returned
    net's ``load.p_mw/q_mvar`` (``scaling`` = 1) are the powers given to ANDES.

    Parameters
    ----------
    net : pandapowerNet
        The network (not modified).
    load_power : {"nominal", "zip"}, default "nominal"
        Load powers: ``p_mw * scaling``, or the ZIP loads' consumption at their own operating point
        (:func:`reference_pf`).
    tol_pu : float, default 1e-13
        Power-flow tolerance (p.u.).
    max_iter : int, default 100
        Maximum iterations (of ``runpp`` and of the ``"zip"`` fixed point).
    """
    import pandapower as pp

    ref = copy.deepcopy(net)
    ld = ref.load
    p_nom = ld["p_mw"].to_numpy(float) * ld["scaling"].to_numpy(float)
    q_nom = ld["q_mvar"].to_numpy(float) * ld["scaling"].to_numpy(float)
    ci_p, cz_p, ci_q, cz_q = _load_zip(net)
    for col in ("const_z_p_percent", "const_i_p_percent", "const_z_q_percent", "const_i_q_percent"):
        ld[col] = 0.0
    ld["scaling"] = 1.0
    ld["p_mw"] = p_nom
    ld["q_mvar"] = q_nom
    kw = dict(numba=False, tolerance_mva=1e-10, calculate_voltage_angles=True, init="dc")
    pp.runpp(ref, **kw)
    if load_power == "nominal":
        return ref
    if load_power != "zip":
        raise ValueError(f"load_power must be 'nominal' or 'zip', not {load_power!r}")
    bus_pos = ref.bus.index.get_indexer(ref.load["bus"])
    vm_old = ref.res_bus["vm_pu"].to_numpy(float).copy()
    for _ in range(max_iter):
        v = ref.res_bus["vm_pu"].to_numpy(float)[bus_pos]
        ref.load["p_mw"] = p_nom * ((1.0 - ci_p - cz_p) + ci_p * v + cz_p * v**2)
        ref.load["q_mvar"] = q_nom * ((1.0 - ci_q - cz_q) + ci_q * v + cz_q * v**2)
        pp.runpp(ref, **{**kw, "init": "results"})
        vm = ref.res_bus["vm_pu"].to_numpy(float)
        if np.max(np.abs(vm - vm_old)) < tol_pu:
            return ref
        vm_old = vm.copy()
    raise RuntimeError("ZIP fixed point did not converge")


def andes_system_from_net(
    net,
    machine: Literal["GENCLS", "GENROU"],
    exciter: Literal[None, "SEXS"] = None,
    load_model: Literal["Z", "I", "P", "IZ"] = "Z",
    machine_params: dict[str, Any] | None = None,
    *,
    load_power: Literal["nominal", "zip"] = "nominal",
    governor: Literal[None, "TGOV1N"] = None,
    extra_devices: Sequence[tuple[str, dict[str, Any]]] = (),
    config_option: Sequence[str] = (),
    run_pf: bool = True,
):
    """Convert a pandapower net into a set-up ANDES ``System`` (power flow solved if ``run_pf``).

    ``machine_params`` overrides ANDES parameter values (machine base) of every generator, e.g.
    ``{"D": 0.0}``. ``extra_devices`` are ``(model, params)`` pairs added before ``setup()`` (events
    such as ``Alter``/``Toggle`` must be). Device idx: buses ``"B<pp index>"``, generators
    ``"G_<sgen name>"`` (static ``"PV_<name>"``, exciter ``"AVR_<name>"``, governor
    ``"GOV_<name>"``), loads ``"PQ_<load name>"``. ``ss.mvmpc`` holds the mapping and the
    reference pandapower net (``ss.mvmpc["ref_net"]``, see :func:`reference_pf`).

    Parameters
    ----------
    net : pandapowerNet
        The network (one ext_grid).
    machine : {"GENCLS", "GENROU"}
        Generator model of every DG (classical or round rotor).
    exciter : {None, "SEXS"}, default None
        Exciter of every DG; None: constant EMF.
    load_model : {"Z", "I", "P", "IZ"}, default "Z"
        ANDES' load conversion before TDS (constant impedance, current, power; IZ: P constant
        current, Q constant impedance).
    machine_params : dict, optional
        ANDES parameter values (machine base) overriding every generator's, e.g. ``{"D": 0.0}``.
    load_power : {"nominal", "zip"}, default "nominal"
        Load powers: ``p_mw * scaling``, or the ZIP loads' consumption at their own operating point
        (:func:`reference_pf`).
    governor : {None, "TGOV1N"}, default None
        Governor of every DG; None: constant mechanical power.
    extra_devices : sequence of (str, dict)
        ``(model, params)`` pairs added before ``setup()``, e.g. ``Alter``/``Toggle`` events.
    config_option : sequence of str
        Extra ANDES ``config_option`` entries (``"Model.field=value"``), after this function's.
    run_pf : bool, default True
        Solve ANDES' power flow.
    """
    import andes
    from pandapower.pypower.idx_brch import (
        BR_B_ASYM,
        BR_G_ASYM,
        BR_R_ASYM,
        BR_X_ASYM,
    )
    from pandapower.pypower.idx_bus import BS, GS

    _quiet_andes()
    if load_model not in _LOAD_CONFIG:
        raise ValueError(f"load_model must be one of {sorted(_LOAD_CONFIG)}")
    if len(net.ext_grid) != 1:
        raise ValueError("exactly one ext_grid expected")

    ref = reference_pf(net, load_power)
    # pandapower's branch model (the Ybus of its power flow; loads do not enter it).
    ppc = ref._ppc
    branch = np.real(ppc["branch"])
    if np.any(branch[:, [BR_R_ASYM, BR_X_ASYM, BR_G_ASYM, BR_B_ASYM]] != 0):
        raise NotImplementedError("asymmetric pandapower branches are not supported")
    if np.any(np.real(ppc["bus"][:, [GS, BS]]) != 0):
        raise NotImplementedError("bus shunts are not supported")
    lookup = ref._pd2ppc_lookups["bus"]
    ppc2pd = {int(lookup[b]): int(b) for b in net.bus.index}
    sb = float(net.sn_mva)
    fn = float(net.f_hz)
    vn = net.bus["vn_kv"].astype(float)

    p2p, p2i, p2z, q2q, q2i, q2z = _LOAD_CONFIG[load_model]
    options = [
        f"System.mva={sb!r}",
        f"System.freq={fn!r}",
        "PFlow.tol=1e-11",
        "PQ.pq2z=0",
        f"PQ.p2p={p2p}",
        f"PQ.p2i={p2i}",
        f"PQ.p2z={p2z}",
        f"PQ.q2q={q2q}",
        f"PQ.q2i={q2i}",
        f"PQ.q2z={q2z}",
        "PV.pv2pq=1",
        *config_option,
    ]
    ss = andes.System(default_config=True, config_option=options)

    _add_network(ss, net, branch, ppc2pd, vn, sb, fn)
    params = _machine_params(machine)
    params.update(machine_params or {})
    dg_names = [_add_dg(ss, sg, vn, sb, fn, machine, params, exciter, governor)
                for _, sg in net.sgen.iterrows() if sg["in_service"]]
    load_names = _add_loads(ss, net, ref, vn, sb)
    for model, dev in extra_devices:
        ss.add(model, dict(dev))
    ss.setup()
    ss.mvmpc = dict(
        bus_idx=[_bid(b) for b in net.bus.index],
        bus_names=[str(x) for x in net.bus["name"]],
        dg_names=dg_names,
        gen_idx=[f"G_{n}" for n in dg_names],
        load_names=load_names,
        machine=machine,
        load_model=load_model,
        ref_net=ref,
        sn_mva=sb,
    )
    if run_pf:
        ss.PFlow.run()
        if not ss.PFlow.converged or ss.exit_code != 0:
            raise RuntimeError("ANDES power flow did not converge")
    return ss

def _bid(b: int) -> str:
    """The ANDES bus index of pandapower bus ``b``."""
    return f"B{int(b)}"


def _add_network(ss: Any, net: Any, branch: np.ndarray, ppc2pd: dict[int, int], vn: Any,
                 sb: float, fn: float) -> None:
    """The buses, pandapower's branch model (one ANDES ``Line`` per in-service branch of its
    power flow's Ybus) and the external grid as the slack."""
    from pandapower.pypower.idx_brch import (
        BR_B,
        BR_G,
        BR_R,
        BR_STATUS,
        BR_X,
        F_BUS,
        SHIFT,
        T_BUS,
        TAP,
    )

    for b in net.bus.index:
        ss.add("Bus", dict(idx=_bid(b), name=str(net.bus.at[b, "name"]), Vn=float(vn[b])))
    for k, br in enumerate(branch):
        if br[BR_STATUS] == 0:
            continue
        f, t = ppc2pd[int(br[F_BUS])], ppc2pd[int(br[T_BUS])]
        tap = float(br[TAP]) if br[TAP] != 0 else 1.0
        ss.add(
            "Line",
            dict(
                idx=f"BR{k}",
                bus1=_bid(f),
                bus2=_bid(t),
                Sn=sb,
                fn=fn,
                Vn1=float(vn[f]),
                Vn2=float(vn[t]),
                r=float(br[BR_R]) - _LINE_EPS,
                x=float(br[BR_X]) - _LINE_EPS,
                b=float(br[BR_B]),
                g=float(br[BR_G]),
                tap=tap,
                phi=float(np.deg2rad(br[SHIFT])),
                trans=int(tap != 1.0 or vn[f] != vn[t]),
            ),
        )
    eg = net.ext_grid.iloc[0]
    ss.add(
        "Slack",
        dict(
            idx="SLACK",
            name=str(eg["name"]),
            bus=_bid(eg["bus"]),
            Vn=float(vn[eg["bus"]]),
            Sn=100.0,
            v0=float(eg["vm_pu"]),
            a0=float(np.deg2rad(eg["va_degree"])),
        ),
    )


def _add_dg(ss: Any, sg: Any, vn: Any, sb: float, fn: float, machine: str,
            params: dict[str, Any], exciter: str | None, governor: str | None) -> str:
    """One DG: its power-flow ``PV`` (P and Q fixed at the net's), the machine, its exciter and
    governor; returns its name."""
    name = str(sg["name"])
    bus = int(sg["bus"])
    p = float(sg["p_mw"] * sg["scaling"]) / sb
    q = float(sg["q_mvar"] * sg["scaling"]) / sb
    sn = float(sg["sn_mva"])
    ss.add(
        "PV",
        dict(
            idx=f"PV_{name}",
            name=name,
            bus=_bid(bus),
            Vn=float(vn[bus]),
            Sn=sn,
            p0=p,
            q0=q,
            qmax=q,
            qmin=q,
            pmax=999.0,
            pmin=-999.0,
            v0=1.0,
        ),
    )
    ss.add(
        machine,
        dict(
            idx=f"G_{name}",
            name=name,
            bus=_bid(bus),
            gen=f"PV_{name}",
            Vn=float(vn[bus]),
            Sn=sn,
            fn=fn,
            **params,
        ),
    )
    if exciter == "SEXS":
        avr = machine_data()["avr"]
        ss.add(
            "SEXS",
            dict(
                idx=f"AVR_{name}",
                syn=f"G_{name}",
                EMIN=avr["efd_min_pu"],
                EMAX=avr["efd_max_pu"],
            ),
        )
    elif exciter is not None:
        raise ValueError(f"unsupported exciter {exciter!r}")
    if governor == "TGOV1N":
        t_pm = machine_data()["prime_mover"]["t_s"]
        ss.add(
            "TGOV1N",
            dict(
                idx=f"GOV_{name}",
                syn=f"G_{name}",
                R=1e4,
                T1=t_pm,
                T2=1.0,
                T3=1.0,
                Dt=0.0,
                VMAX=2.0,
                VMIN=0.0,
            ),
        )
    elif governor is not None:
        raise ValueError(f"unsupported governor {governor!r}")
    return name


def _add_loads(ss: Any, net: Any, ref: Any, vn: Any, sb: float) -> list[str]:
    """One ``PQ`` per in-service load at its consumption in the reference power flow ``ref``;
    returns their names."""
    load_names: list[str] = []
    for i, ld in net.load.iterrows():
        if not ld["in_service"]:
            continue
        name = str(ld["name"])
        load_names.append(name)
        bus = int(ld["bus"])
        ss.add(
            "PQ",
            dict(
                idx=f"PQ_{name}",
                name=name,
                bus=_bid(bus),
                Vn=float(vn[bus]),
                p0=float(ref.load.at[i, "p_mw"]) / sb,
                q0=float(ref.load.at[i, "q_mvar"]) / sb,
                vmax=10.0,
                vmin=0.01,
            ),
        )
    return load_names



def _load_alter_devices(load_name: str, factor: float, t: float, load_model: str, tag: str):
    out = []
    for src in _LOAD_ALTER_SRC[load_model]:
        out.append(
            (
                "Alter",
                dict(
                    idx=f"ALT_{tag}_{src}",
                    t=float(t),
                    model="PQ",
                    dev=f"PQ_{load_name}",
                    src=src,
                    attr="v",
                    method="*",
                    amount=float(factor),
                ),
            )
        )
    return out


def _bus_uids(ss) -> np.ndarray:
    return np.asarray(ss.Bus.idx2uid(ss.mvmpc["bus_idx"]), dtype=int)


def _gen_uids(ss, model) -> np.ndarray:
    return np.asarray(model.idx2uid(ss.mvmpc["gen_idx"]), dtype=int)


def run_andes_load_step(
    net,
    load_name: str = "N08",
    scale: float = 2.0,
    t_event_s: float = 1.0,
    t_end_s: float = 10.0,
    h_s: float = 0.01,
    machine: Literal["GENCLS", "GENROU"] = "GENCLS",
    *,
    load_power: Literal["nominal", "zip"] = "nominal",
    tol: float = 1e-9,
) -> dict[str, Any]:
    """The peer-check case: a step of load ``load_name`` (P and Q × ``scale``) at ``t_event_s``.

    Classical machines (``[sync2]``, ra = 0), no AVR/governor (constant EMF and mechanical power),
    constant-impedance loads, infinite bus at the ext_grid; fixed-step implicit trapezoidal
    integration with step ``h_s`` and Newton tolerance ``tol`` (system p.u., 1 MVA base).

    Returns ``t_s`` (n,), ``delta_rad``/``omega_pu`` (n, n_dg) in sgen order (δ w.r.t. the
    slack's fixed frame; the slack has no dynamics, so no reference correction is needed),
    ``vm_pu`` and ``va_rad`` (n, n_bus) in pandapower bus order, ``pe_pu``/``qe_pu`` (n, n_dg,
    machine base), ``dg_bus_pos`` (column of each DG's bus in ``vm_pu``), ``bus_names``,
    ``dg_names``, ``wall_s`` (TDS only), ``setup_s``, ``andes_version``, ``exit_code``. The time
    grid is ``k·h`` up to the event, then ``t_event + 1e-4 + k·h`` (module docstring, Events).

    Parameters
    ----------
    net : pandapowerNet
        The network (one ext_grid).
    load_name : str, default ``"N08"``
        The load stepped.
    scale : float, default 2.0
        Factor on its P and Q.
    t_event_s : float, default 1.0
        Time of the step (s).
    t_end_s : float, default 10.0
        Simulated time (s).
    h_s : float, default 0.01
        Integration step (s).
    machine : {"GENCLS", "GENROU"}, default "GENCLS"
        Generator model of every DG.
    load_power : {"nominal", "zip"}, default "nominal"
        Load powers: ``p_mw * scaling``, or the ZIP loads' consumption at their own operating point
        (:func:`reference_pf`).
    tol : float, default 1e-9
        Newton tolerance (system p.u., 1 MVA base).
    """
    import andes

    t0 = time.perf_counter()
    ss = andes_system_from_net(
        net,
        machine,
        None,
        "Z",
        load_power=load_power,
        extra_devices=_load_alter_devices(load_name, scale, t_event_s, "Z", "step"),
        config_option=[
            "TDS.fixt=1",
            "TDS.shrinkt=0",
            f"TDS.tol={tol!r}",
            f"TDS.tstep={h_s!r}",
            f"TDS.tf={t_end_s!r}",
            "TDS.criteria=0",
        ],
    )
    setup_s = time.perf_counter() - t0
    ss.TDS.config.no_tqdm = 1
    t1 = time.perf_counter()
    ss.TDS.run()
    wall_s = time.perf_counter() - t1
    if ss.exit_code != 0:
        raise RuntimeError(f"ANDES TDS failed (exit_code {ss.exit_code})")
    ts = ss.dae.ts
    t = np.asarray(ts.t, dtype=float)
    x = np.asarray(ts.x, dtype=float)
    y = np.asarray(ts.y, dtype=float)
    gen = getattr(ss, machine)
    gu = _gen_uids(ss, gen)
    bu = _bus_uids(ss)
    sn = np.asarray(gen.Sn.v, dtype=float)[gu]
    return dict(
        t_s=t,
        delta_rad=x[:, np.asarray(gen.delta.a)[gu]],
        omega_pu=x[:, np.asarray(gen.omega.a)[gu]],
        vm_pu=y[:, np.asarray(ss.Bus.v.a)[bu]],
        va_rad=y[:, np.asarray(ss.Bus.a.a)[bu]],
        pe_pu=y[:, np.asarray(gen.Pe.a)[gu]] * ss.mvmpc["sn_mva"] / sn,
        qe_pu=y[:, np.asarray(gen.Qe.a)[gu]] * ss.mvmpc["sn_mva"] / sn,
        dg_bus_pos=np.asarray([ss.mvmpc["bus_idx"].index(b) for b in gen.bus.v], int)[gu],
        bus_names=list(ss.mvmpc["bus_names"]),
        dg_names=list(ss.mvmpc["dg_names"]),
        wall_s=wall_s,
        setup_s=setup_s,
        andes_version=andes.__version__,
        exit_code=int(ss.exit_code),
    )


def time_andes_experiment1(
    net_hour: str = "7am",
    h_s: float = 0.1,
    t_end_s: float = 800.0,
    *,
    chunk_s: float = 2.0,
    events: Sequence[tuple[float, str, str, float]] = EXPERIMENT1_EVENTS,
) -> dict[str, Any]:
    """Speed baseline: Experiment 1 on ANDES (GENROU + SEXS + TGOV1N lag on every DG, Z loads).

    TDS runs in ``chunk_s`` chunks with ``save_every = 0``; at each boundary the generator P/Q and
    all bus voltages are copied to numpy and a trivial "controller" computation is done (a
    stand-in for the PF/MPC loop). ``wall_s`` covers only this loop (not the ANDES code generation,
    which must have happened before — ``andes prepare`` — nor the system build/PF/TDS init, reported
    as ``setup_s``). Table 1 events are ``Alter`` devices (see the module docstring).

    Parameters
    ----------
    net_hour : str, default ``"7am"``
        The benchmark hour of the net.
    h_s : float, default 0.1
        Integration step (s).
    t_end_s : float, default 800.0
        Simulated time (s).
    chunk_s : float, default 2.0
        Length (s) of the TDS chunks between two read-outs.
    events : sequence of (float, str, str, float)
        (time s, ``"load"``/``"dg"``, element, value): load factor on P and Q, or a DG's final P
        (MW); default :data:`EXPERIMENT1_EVENTS`.
    """
    import andes

    from mvmpc.network import benchmark_net

    net = benchmark_net(net_hour)
    sb = float(net.sn_mva)
    sgen_p = dict(zip(net.sgen["name"], net.sgen["p_mw"] * net.sgen["scaling"], strict=True))
    extra: list[tuple[str, dict[str, Any]]] = []
    for k, (t_ev, kind, name, value) in enumerate(events):
        if kind == "load":
            extra += _load_alter_devices(name, value, t_ev, "Z", f"ev{k}")
        elif kind == "dg":
            extra.append(
                (
                    "Alter",
                    dict(
                        idx=f"ALT_ev{k}_pref",
                        t=float(t_ev),
                        model="TGOV1N",
                        dev=f"GOV_{name}",
                        src="pref0",
                        attr="v",
                        method="+",
                        amount=(float(value) - float(sgen_p[name])) / sb,
                    ),
                )
            )
        else:
            raise ValueError(f"unknown event kind {kind!r}")
    t0 = time.perf_counter()
    ss = andes_system_from_net(
        net,
        "GENROU",
        "SEXS",
        "Z",
        governor="TGOV1N",
        extra_devices=extra,
        config_option=[f"TDS.tstep={h_s!r}", "TDS.save_every=0", "TDS.fixt=1"],
    )
    ss.TDS.config.no_tqdm = 1
    ss.TDS.config.save_every = 0
    ss.TDS.config.tf = 0.0
    ss.TDS.init()
    setup_s = time.perf_counter() - t0
    gen = ss.GENROU
    gu = _gen_uids(ss, gen)
    bu = _bus_uids(ss)
    n_chunks = round(t_end_s / chunk_s)
    ok = ss.exit_code == 0
    vm_max, pf_min = 0.0, 1.0
    t1 = time.perf_counter()
    for k in range(1, n_chunks + 1):
        ss.TDS.config.tf = k * chunk_s
        ss.TDS.run()
        if ss.exit_code != 0:
            ok = False
            break
        # the "PF loop in Python": read measurements, do a trivial controller computation
        p = np.asarray(gen.Pe.v)[gu] * sb
        q = np.asarray(gen.Qe.v)[gu] * sb
        vm = np.asarray(ss.Bus.v.v)[bu]
        pf = np.abs(p) / np.maximum(np.hypot(p, q), 1e-9)
        vm_max, pf_min = max(vm_max, float(vm.max())), min(pf_min, float(pf.min()))
    wall_s = time.perf_counter() - t1
    ok = ok and bool(np.isfinite(ss.dae.x).all() and np.isfinite(ss.dae.y).all())
    ok = ok and abs(float(ss.dae.t) - t_end_s) < 1e-6 * max(1.0, t_end_s)
    return dict(
        wall_s=wall_s,
        setup_s=setup_s,
        t_end_s=float(t_end_s),
        t_reached_s=float(ss.dae.t),
        h_s=float(h_s),
        n_chunks=n_chunks,
        andes_version=andes.__version__,
        ok=bool(ok),
        p_dg_mw_final=(np.asarray(gen.Pe.v)[gu] * sb).tolist(),
        vm_max_pu=vm_max,
        pf_min=pf_min,
    )
