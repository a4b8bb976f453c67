"""mvmpc.plant."""
