"""mvmpc.identification."""
