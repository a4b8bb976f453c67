"""Held-out validation of an identified model: its prediction of a random-binary experiment.

:func:`validate_model` runs (or takes) a random-binary experiment with measurement noise
(:func:`~mvmpc.identification.experiments.prbs_experiment`) and :func:`evaluate` compares the
model's simulation with it per output (fit = 1 - NRMSE and VAF,
:mod:`mvmpc.identification.metrics`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mvmpc.identification.config import IdentificationConfig, PlantLike
from mvmpc.identification.experiments import ExperimentRecord, prbs_experiment
from mvmpc.identification.metrics import nrmse, vaf
from mvmpc.identification.model import ImpulseResponseModel

__all__ = ["ValidationResult", "evaluate", "validate_model"]


@dataclass(frozen=True, eq=False)
class ValidationResult:
    """Fit of a model on a record.

    Attributes
    ----------
    output_names : tuple of str
    nrmse : numpy.ndarray, shape (ny,)
        Normalised-RMSE fit per output (1 perfect, 0 = mean predictor), see
        :func:`~mvmpc.identification.metrics.nrmse`.
    vaf : numpy.ndarray, shape (ny,)
        Variance accounted for per output (1 perfect; bias-blind).
    y_pred : numpy.ndarray, shape (N, ny)
        Model prediction (p.u. deviations).
    record : ExperimentRecord
        The data compared with.
    """

    output_names: tuple[str, ...]
    nrmse: NDArray[np.float64]
    vaf: NDArray[np.float64]
    y_pred: NDArray[np.float64]
    record: ExperimentRecord

    def summary(self) -> dict[str, dict[str, float]]:
        """``{bus: {"nrmse": ..., "vaf": ...}}`` as plain floats."""
        return {
            n: {"nrmse": float(a), "vaf": float(b)}
            for n, a, b in zip(self.output_names, self.nrmse, self.vaf, strict=True)
        }


def evaluate(model: ImpulseResponseModel, record: ExperimentRecord) -> ValidationResult:
    """Simulate ``model`` on ``record``'s inputs and compare with its measured outputs.

    Parameters
    ----------
    model : ImpulseResponseModel
        The model to simulate.
    record : ExperimentRecord
        Inputs, disturbances and measured outputs (deviations).
    """
    if record.u.shape[1] != model.nu or record.d.shape[1] != model.nd:
        raise ValueError(
            f"record has {record.u.shape[1]} inputs and {record.d.shape[1]} disturbances, model "
            f"{model.nu} and {model.nd}"
        )
    y_pred = model.simulate(record.u, record.d)
    return ValidationResult(
        output_names=model.output_names,
        nrmse=np.atleast_1d(nrmse(record.y, y_pred)),
        vaf=np.atleast_1d(vaf(record.y, y_pred)),
        y_pred=y_pred,
        record=record,
    )


def validate_model(
    model: ImpulseResponseModel,
    make_plant: Callable[[], PlantLike],
    config: IdentificationConfig,
    *,
    seed: int | None = None,
    record: ExperimentRecord | None = None,
) -> ValidationResult:
    """Held-out validation: a new random-binary experiment (``config.validation_seed``) and the fit.

    ``record``: that experiment already run (:func:`prbs_experiment` with the same config and
    seed; it does not depend on the model), e.g. beside the identification's experiments.

    Parameters
    ----------
    model : ImpulseResponseModel
        The model to validate.
    make_plant : callable
        Returns a fresh plant at the operating point (:class:`PlantLike`), one per experiment.
    config : IdentificationConfig
        The experiment settings (channels, amplitudes, sampling time in s, noise).
    seed : int, optional
        Seed of the validation experiment; default ``config.validation_seed``.
    record : ExperimentRecord, optional
        That experiment already run (it does not depend on the model).

    Raises
    ------
    ModelCompatibilityError
        If the model's channels or sampling time do not match ``config``.
    """
    model.check_compatible(
        output_names=config.output_buses,
        input_names=config.input_names,
        disturbance_names=config.disturbance_names,
        sampling_time_s=config.sampling_time_s,
    )
    rec = record if record is not None else prbs_experiment(
        make_plant, config, seed=config.validation_seed if seed is None else seed
    )
    return evaluate(model, rec)
