"""Studies: the jobs that run many closed loops and write their results and reports.

``reproduce`` (the paper's Experiments 1 and 2), ``compare`` (the MPC against the baselines, on
the benchmark or a user's net, with ``compare_config``), ``day`` (24 hours on the quasi-static
plant) and ``sweep`` (Monte Carlo scenarios on Dask, with ``sweep_spec``). They sit above
:mod:`mvmpc.report`: they compute KPIs, draw figures and write HTML with it, while
:mod:`mvmpc.scenarios` (experiment definitions, scenario files, the closed-loop runner) stays
below it.
"""
