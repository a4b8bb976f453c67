"""Identify the paper's impulse-response model on mvmpc's RMS plant of a network.

Each experiment starts from a copy of one plant built at the operating point (manipulated DGs at
unity power factor, the others at their power-flow Q), so every experiment sees the same steady
state, as repeated experiments on a real network at the same hour would.

With ``input_kind="q"`` the manipulated DGs start instead in Q mode at Q = 0 (the same power flow:
unity power factor is Q = 0) and the model's inputs are their Q references in p.u. of their ratings
(channels ``q_ref:<DG>``), see :class:`~mvmpc.identification.config.IdentificationConfig`.
"""

from __future__ import annotations

import copy
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Literal

import numpy as np
import pandapower as pp

from mvmpc.identification.config import IdentificationConfig
from mvmpc.identification.experiments import identify_fir, identify_step, prbs_experiment
from mvmpc.identification.model import ImpulseResponseModel
from mvmpc.identification.validation import ValidationResult, validate_model
from mvmpc.network import HOURS, benchmark_net, control_setup
from mvmpc.network.content import ByContent, net_fingerprint
from mvmpc.network.control_setup import ControlSetup
from mvmpc.network.net_copy import copy_net
from mvmpc.plant import PLANT_VERSION, Plant, PlantConfig


@dataclass(frozen=True)
class IdentifyResult:
    """An identified model and how well it predicts a held-out experiment.

    Attributes
    ----------
    model : ImpulseResponseModel
    validation : ValidationResult or None
        The held-out fit; None without validation, or while it is still being computed
        (``pending``: see :meth:`resolved`).
    wall_s : float
        Wall time (s) until the model was ready (the look-up for a cached result); the
        validation runs beside it (``validation_wall_s``).
    config : IdentificationConfig
    cached : bool
        The result came from the content-keyed cache of :func:`identify_on_net`.
    pending : PendingValidation or None
        The held-out validation while it runs in a background thread (``defer_validation``).
    validation_wall_s : float or None
        Wall time (s) of the held-out experiment and fit (in their own thread, beside the
        identification's experiments and, deferred, the caller's work); None without one.
    """

    model: ImpulseResponseModel
    validation: ValidationResult | None
    wall_s: float
    config: IdentificationConfig = field(repr=False)
    cached: bool = False
    pending: PendingValidation | None = field(default=None, repr=False, compare=False)
    validation_wall_s: float | None = None

    def resolved(self) -> IdentifyResult:
        """This result with its held-out validation (waiting for it if it is still running;
        the validation's own exception if it failed); itself when nothing is pending."""
        if self.pending is None:
            return self
        val, wall_s = self.pending.result()
        return replace(self, validation=copy.deepcopy(val), validation_wall_s=wall_s,
                       pending=None)

    def seeds(self) -> dict[str, int]:
        """The random seeds of the experiments (``seed``) and of the held-out one
        (``validation_seed``), as a study's provenance records them."""
        return {"seed": self.config.seed, "validation_seed": self.config.validation_seed}

    def summary(self) -> dict:
        """JSON-ready summary: method, operating point, fit per output, wall time."""
        out = {
            "method": self.model.method, "operating_point": self.model.operating_point,
            "network": self.model.network, "M": self.model.M,
            "sampling_time_s": self.model.sampling_time_s, "wall_s": self.wall_s,
            "validation_wall_s": self.validation_wall_s,
            "pf_step": self.config.pf_step, "p_step_frac": self.config.p_step_frac,
            "q_step_frac": self.config.q_step_frac,
            "input_kind": self.config.input_kind,
            "q_input_step_pu": self.config.q_input_step_pu,
            "validation_noise_std_vm_pu": self.config.noise_std_vm_pu,
            **self.seeds(),
        }
        if self.pending is not None:
            out["validation"] = "pending"
        elif self.validation is not None:
            out["validation"] = {
                n: {"nrmse": float(v["nrmse"]), "vaf": float(v["vaf"])}
                for n, v in self.validation.summary().items()
            }
        return out


def network_label(net: pp.pandapowerNet) -> str:
    """The name stored in a model's ``network`` field (checked when a model is reused)."""
    return str(net.name or "unnamed network").split(" at ")[0].replace(" 1am", "").replace(
        " 7am", "").replace(" 1pm", "").replace(" 7pm", "")


def identify_on_net(
    net: pp.pandapowerNet,
    operating_point: str,
    *,
    method: Literal["step", "fir"] = "step",
    setup: ControlSetup | None = None,
    plant_config: PlantConfig | None = None,
    validate: bool = True,
    config: IdentificationConfig | None = None,
    input_kind: Literal["pf", "q"] | None = None,
    cache: bool = True,
    defer_validation: bool = False,
) -> IdentifyResult:
    """Identify the model of ``net`` with the paper's experiments (or a least-squares FIR fit).

    Parameters
    ----------
    net : pandapowerNet
        The operating point (loads, DG P) at which to identify.
    operating_point : str
        Label stored in the model (e.g. ``"7am"``).
    method : {"step", "fir"}
        ``"step"``: one step per input and disturbance channel (the paper's "simple
        experiments"); ``"fir"``: regularised least squares on one random-binary experiment with
        measurement noise.
    setup : ControlSetup, optional
        Controlled nodes, manipulated and disturbance DGs, T, M (default: the paper's).
    plant_config : PlantConfig, optional
    validate : bool
        Also run a held-out random-binary experiment and report NRMSE / VAF per output.
    config : IdentificationConfig, optional
        Default: :meth:`IdentificationConfig.from_control_setup` with the net's ratings and
        ``input_kind``.
    input_kind : {"pf", "q"} or None
        ``"pf"``: inputs are the manipulated DGs' power-factor references, the plant starts them in
        pf mode at pf 1 (the paper's model). ``"q"``: inputs are their Q references in p.u. of
        their rating, the plant starts them in Q mode at Q = 0 (the net's ``q_mvar`` of those DGs
        is set to 0 first). None: ``config.input_kind`` if a config is given, else ``"pf"``.
    cache : bool
        Look the result up by content first (default; see Notes). ``False`` always runs the
        experiments.
    defer_validation : bool
        Return as soon as the model is identified, the held-out validation still running in a
        background thread (its plant kernels release the GIL: on a free core it costs the
        caller no time); the result's ``pending`` holds it, :meth:`IdentifyResult.resolved`
        waits for it. Default False: the validation is in the result.

    Raises
    ------
    ValueError
        If ``input_kind`` contradicts ``config.input_kind``, or for an unknown ``method``.

    Notes
    -----
    The experiments are deterministic simulations (the noise is seeded), so the result is a
    pure function of the net's content, the arguments and the settings, and costs seconds: it
    is kept in a ``functools.lru_cache`` (:func:`_cached_identify`, 16 entries) keyed by
    :func:`mvmpc.network.content.net_fingerprint` of ``net``, the other arguments, and the
    ``repr`` of ``setup``, ``plant_config`` and ``config`` (not by object identity). Every call
    returns its own deep copy, ``cached=True`` on a hit.
    """
    if cache:
        w0 = time.perf_counter()
        setup = setup or control_setup()
        hits = _cached_identify.cache_info().hits
        res = _cached_identify(
            ByContent(net, net_fingerprint(net)), operating_point, method, setup,
            ByContent(plant_config, repr(plant_config)), validate,
            ByContent(config, repr(config)), input_kind,
        )
        if _cached_identify.cache_info().hits > hits:
            res = replace(_copy(res), wall_s=time.perf_counter() - w0, cached=True)
        else:
            res = _copy(res)
    else:
        res = _identify(net, operating_point, method=method, setup=setup,
                        plant_config=plant_config, validate=validate, config=config,
                        input_kind=input_kind)
    return res if defer_validation else res.resolved()


def _copy(res: IdentifyResult) -> IdentifyResult:
    """An independent copy: the model rebuilt (its arrays copied read-only, its ``info``
    normalised anew), the validation deep-copied (a pending one is shared, and copied by
    :meth:`IdentifyResult.resolved`), the frozen config shared."""
    return replace(res, model=replace(res.model), validation=copy.deepcopy(res.validation))


@lru_cache(maxsize=16)
def _cached_identify(net: ByContent, operating_point: str, method: str, setup: ControlSetup,
                     plant_config: ByContent, validate: bool, config: ByContent,
                     input_kind: str | None) -> IdentifyResult:
    """:func:`_identify` by content (the keys drop their objects once used); never handed out.
    A cached result may hold its validation still pending: every copy resolves it from the one
    background computation."""
    return _identify(net.release(), operating_point, method=method, setup=setup,  # type: ignore[arg-type]
                     plant_config=plant_config.release(), validate=validate,
                     config=config.release(), input_kind=input_kind)  # type: ignore[arg-type]


def _identify(
    net: pp.pandapowerNet,
    operating_point: str,
    *,
    method: Literal["step", "fir"],
    setup: ControlSetup | None,
    plant_config: PlantConfig | None,
    validate: bool,
    config: IdentificationConfig | None,
    input_kind: Literal["pf", "q"] | None,
) -> IdentifyResult:
    """The experiments and the fit (the body of :func:`identify_on_net`)."""
    if input_kind is None:
        input_kind = config.input_kind if config is not None else "pf"
    if input_kind not in ("pf", "q"):
        raise ValueError(f"input_kind must be 'pf' or 'q', got {input_kind!r}")
    if config is not None and config.input_kind != input_kind:
        raise ValueError(
            f"input_kind={input_kind!r} contradicts config.input_kind={config.input_kind!r}"
        )
    setup = setup or control_setup()
    w0 = time.perf_counter()
    if input_kind == "pf":
        base = Plant(net, plant_config, initial_pf=dict.fromkeys(setup.manipulated_dgs, 1.0))
    else:
        # Without initial_pf the plant starts every DG in Q mode at the net's q_mvar: make that 0
        # for the manipulated DGs (the benchmark's is 0 already: unity power factor).
        net = copy_net(net)
        manip = net.sgen.name.isin(list(setup.manipulated_dgs)).to_numpy()
        net.sgen.loc[manip, "q_mvar"] = 0.0
        base = Plant(net, plant_config)

    def make_plant() -> Plant:
        return copy.deepcopy(base)

    rating = dict(zip(net.sgen.name, net.sgen.sn_mva.astype(float), strict=True))
    cfg = config or IdentificationConfig.from_control_setup(setup, rating, input_kind=input_kind)
    label = network_label(net)
    kw = dict(operating_point=operating_point, network=label, plant_version=PLANT_VERSION)
    if method not in ("step", "fir"):
        raise ValueError(f"unknown identification method {method!r}; allowed: step, fir")
    # The held-out experiment does not depend on the model: it runs in a thread beside the
    # identification's own experiments (the plant's kernels release the GIL), on its own copy of
    # the plant, so the result is the serial one; the fit waits for the model, and the caller
    # does not wait for the fit (IdentifyResult.pending).
    model_ready: Future = Future()
    pending = PendingValidation(make_plant, cfg, model_ready) if validate else None
    try:
        if method == "step":
            model = identify_step(make_plant, cfg, **kw).model
        else:
            model = identify_fir(make_plant, cfg, **kw).model
    except BaseException as exc:
        model_ready.set_exception(exc)
        raise
    model_ready.set_result(model)
    return IdentifyResult(model=model, validation=None, wall_s=time.perf_counter() - w0,
                          config=cfg, pending=pending)


class PendingValidation:
    """The held-out random-binary experiment and the model's fit on it, running in a thread.

    :meth:`result` waits for the thread to end (so that nothing runs beside a later
    ``os.fork``) and returns the :class:`ValidationResult` with the thread's wall time (s), or
    raises the exception the experiment or the fit raised.
    """

    def __init__(self, make_plant: Callable[[], Plant], cfg: IdentificationConfig,
                 model_ready: Future) -> None:
        self._out: Future = Future()

        def work() -> None:
            try:
                w0 = time.perf_counter()
                record = prbs_experiment(make_plant, cfg, seed=cfg.validation_seed)
                val = validate_model(model_ready.result(), make_plant, cfg, record=record)
                self._out.set_result((val, time.perf_counter() - w0))
            except BaseException as exc:  # handed to whoever waits for the result
                self._out.set_exception(exc)

        self._thread = threading.Thread(target=work, name="mvmpc-validation")
        self._thread.start()

    def result(self) -> tuple[ValidationResult, float]:
        """``(validation, wall_s)``, once the thread has ended."""
        self._thread.join()
        return self._out.result()


def identify_benchmark(
    hour: str = "7am",
    *,
    method: Literal["step", "fir"] = "step",
    setup: ControlSetup | None = None,
    validate: bool = True,
    input_kind: Literal["pf", "q"] = "pf",
    defer_validation: bool = False,
) -> IdentifyResult:
    """:func:`identify_on_net` on the paper's benchmark at ``hour``.

    ``input_kind="q"`` identifies the model with the manipulated DGs' Q references (p.u. of
    rating) as inputs instead of their power-factor references; ``defer_validation`` as in
    :func:`identify_on_net`.
    """
    return identify_on_net(benchmark_net(hour), hour, method=method, setup=setup,
                           validate=validate, input_kind=input_kind,
                           defer_validation=defer_validation)


def identify_all_hours(
    method: Literal["step", "fir"] = "step",
    input_kind: Literal["pf", "q"] = "pf",
    *,
    hours: tuple[str, ...] = HOURS,
    setup: ControlSetup | None = None,
) -> dict[str, ImpulseResponseModel]:
    """One model per operating point of the benchmark (for gain scheduling).

    Parameters
    ----------
    method : {"step", "fir"}
        As in :func:`identify_on_net`.
    input_kind : {"pf", "q"}
        As in :func:`identify_on_net`.
    hours : tuple of str
        Operating points (default the paper's four: 1am, 7am, 1pm, 7pm).
    setup : ControlSetup, optional

    Returns
    -------
    dict of str to ImpulseResponseModel
        ``{hour: model}`` in the order of ``hours``, each model's ``operating_point`` the hour.
        No held-out validation is run (use :func:`identify_benchmark` for that). About 3.5 s per
        hour with ``method="step"``.
    """
    return {
        h: identify_benchmark(h, method=method, setup=setup, validate=False,
                              input_kind=input_kind).model
        for h in hours
    }


def static_gains(model: ImpulseResponseModel) -> np.ndarray:
    """Static (DC) input gains ``sum_i g_i`` of a model, shape (ny, nu).

    p.u. voltage per unit pf (pf inputs) or per p.u. of rating of Q (Q inputs).
    """
    return np.asarray(model.g, dtype=float).sum(axis=0)
