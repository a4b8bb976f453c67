"""The layout of a sweep folder (``mvmpc sweep``): file names and the columns of ``kpis.parquet``.

Shared by the runner (:mod:`mvmpc.studies.sweep`, which writes the folder) and the report
(:mod:`mvmpc.report.sweep_html`, which reads it).
"""

from __future__ import annotations

__all__ = ["ID_COLUMNS", "KPIS_FILE", "KPI_COLUMNS", "RUNS_DIR", "STATUS_COLUMNS", "SWEEP_JSON",
           "VOLATILE_COLUMNS"]

KPIS_FILE = "kpis.parquet"
SWEEP_JSON = "sweep.json"
RUNS_DIR = "runs"

ID_COLUMNS: tuple[str, ...] = (
    "scenario_id", "sweep", "sample", "hour", "strategy", "seed", "plant", "duration_s",
)
"""Columns that say which scenario a row is."""

KPI_COLUMNS: tuple[str, ...] = (
    "violation_integral_pus", "violation_integral_ctrl_pus", "time_outside_s",
    "time_outside_strict_s", "max_violation_pu", "max_abs_dev_pu", "v_max_pu", "v_min_pu",
    "n18_max_pu", "n18_final_pu", "tap_operations", "losses_mwh", "dg_q_energy_mvarh",
    "slack_time_s", "osc_reversals", "pf_tv", "fallbacks", "sim_end_s",
)
"""The KPIs of a run, as :mod:`mvmpc.studies.compare` defines them (all MV buses N02-N32), plus
``sim_end_s``: the simulated time reached (s; shorter than the run when the plant failed)."""

VOLATILE_COLUMNS: tuple[str, ...] = (
    "wallclock_run_s", "wallclock_step_median_us", "wallclock_task_s", "worker", "finished_utc",
)
"""Columns that depend on the machine and the schedule, not on the scenario: wall time of the
closed loop (s), median controller step (µs), the whole task (s), the worker (host:pid) and when
the result arrived. Every other column is deterministic."""

STATUS_COLUMNS: tuple[str, ...] = ("status", "error_type", "error")
