"""mvmpc.scenarios."""
