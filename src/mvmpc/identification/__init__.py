"""Identification of the paper's truncated impulse-response model from plant experiments.

* :mod:`~mvmpc.identification.model`: :class:`ImpulseResponseModel` and its ``.npz`` file format.
* :mod:`~mvmpc.identification.config`: :class:`PlantLike` (what an experiment talks to) and
  :class:`IdentificationConfig` (every setting, validated once).
* :mod:`~mvmpc.identification.experiments`: step and random-binary experiments, the step and
  FIR identifications.
* :mod:`~mvmpc.identification.validation`: held-out validation of a model.
* :mod:`~mvmpc.identification.fir`: :class:`FIRRegressor`, regularised least-squares FIR fit.
* :mod:`~mvmpc.identification.metrics`: :func:`nrmse` (fit) and :func:`vaf`.
"""

from mvmpc.identification.config import IdentificationConfig, PlantLike, SetPRef
from mvmpc.identification.experiments import (
    ExperimentRecord,
    FIRIdentification,
    StepIdentification,
    identify_fir,
    identify_step,
    prbs_experiment,
    step_experiments,
)
from mvmpc.identification.fir import FIRRegressor, lagged_regressor
from mvmpc.identification.metrics import nrmse, vaf
from mvmpc.identification.model import (
    ImpulseResponseModel,
    ModelCompatibilityError,
    ModelFileError,
    fir_response,
)
from mvmpc.identification.validation import ValidationResult, evaluate, validate_model

__all__ = [
    "ExperimentRecord",
    "FIRIdentification",
    "FIRRegressor",
    "IdentificationConfig",
    "ImpulseResponseModel",
    "ModelCompatibilityError",
    "ModelFileError",
    "PlantLike",
    "SetPRef",
    "StepIdentification",
    "ValidationResult",
    "evaluate",
    "fir_response",
    "identify_fir",
    "identify_step",
    "lagged_regressor",
    "nrmse",
    "prbs_experiment",
    "step_experiments",
    "vaf",
    "validate_model",
]
