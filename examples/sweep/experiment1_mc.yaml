# The paper's Experiment 1 (Table 1) at the four hours on the RMS plant, plus one random extra DG
# step per sample: how robust is each MPC variant around the paper's scenario?
# 20 samples x 4 hours x 3 strategies = 240 runs of 800 s.
name: experiment1_mc
seed: 7
n_samples: 20
duration_s: 800
operating_points: [1am, 7am, 1pm, 7pm]
strategies: [mpc_paper, mpc_exact, mpc_smooth]
plant: rms
base_disturbances: experiment1
disturbances:
  - kind: dg_step
    dg: [DG6, DG7]
    final_mw: {uniform: [0.5, 4.0]}
    t_s: {uniform: [350, 550]}
