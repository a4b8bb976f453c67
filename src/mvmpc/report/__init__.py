"""mvmpc.report."""
