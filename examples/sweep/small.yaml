# A small sweep (a minute on two cores): 4 samples x 1 operating point x 2 strategies, 120 s each
# on the quasi-static plant. Run: mvmpc sweep examples/sweep/small.yaml --out sweep_small
name: small
description: DG5 or DG8 steps to a random power at a random time; Q(U) against the exact MPC
seed: 1
n_samples: 4
duration_s: 120
operating_points: [7am]
strategies: [qu_eu, mpc_exact]
plant: quasi_static
disturbances:
  - {kind: dg_step, dg: [DG5, DG8], final_mw: {uniform: [1.0, 3.5]}, t_s: {uniform: [10, 60]}}
