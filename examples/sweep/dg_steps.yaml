# Monte Carlo over DG steps and load changes at two operating points: the local laws, the relay,
# online feedback optimization and mvmpc's MPC against the paper's MPC variants (the pf and
# Q-mode models are identified once, at 7am, as in the paper; mpc and ofo need none).
# 50 samples x 2 hours x 9 strategies = 900 runs of 300 s on the quasi-static plant.
name: dg_steps
description: random DG steps and load scalings, paired across strategies and hours
seed: 20240611
n_samples: 50
duration_s: 300
operating_points: [7am, 1pm]
strategies: [no_control, cosphi_p, qu_ieee1547, qu_eu, relay, mpc_exact, mpc_q_best, ofo, mpc]
plant: quasi_static
base_disturbances: none
disturbances:
  - name: dg
    kind: dg_step
    dg: [DG4, DG5, DG6, DG7, DG8]
    final_mw: {uniform: [0.5, 3.75]}
    t_s: {uniform: [30, 200]}
  - name: load
    kind: load_scale
    load: [N08, N16, N27, N32.2]
    factor: {normal: [1.0, 0.4], min: 0.2, max: 2.0}
    t_s: {uniform: [20, 250]}
  - name: trip
    kind: load_disconnect
    load: [N03, N18]
    t_s: {uniform: [100, 280]}
    probability: 0.25
