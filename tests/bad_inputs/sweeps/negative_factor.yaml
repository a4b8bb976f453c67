name: ok
seed: 1
n_samples: 2
duration_s: 100
operating_points: [7am]
strategies: [qu_eu]
plant: quasi_static
disturbances:
  - {kind: load_scale, load: N08, factor: -1, t_s: {uniform: [10, 90]}}
