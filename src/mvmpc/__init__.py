"""mvmpc: model predictive voltage control of MV networks with distributed generation."""

__version__ = "0.1.0"
