name: my sweep
seed: 1
n_samples: 2
duration_s: 100
operating_points: [7am]
strategies: [qu_eu]
plant: quasi_static
disturbances:
  - {kind: dg_step, dg: [DG5, DG8], final_mw: {uniform: [1, 3.5]}, t_s: {uniform: [10, 90]}}
