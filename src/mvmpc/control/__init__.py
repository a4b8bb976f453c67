"""mvmpc.control."""
