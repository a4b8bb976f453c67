# Experiment 1 of Farina et al. (Table 1) at the 7am operating point, open loop: no MPC, no OLTC
# logic. The DGs the MPC would manipulate (DG4-DG8) hold unity power factor; DG1-DG3 keep their
# initial reactive power (0 Mvar). Run with
#   mvmpc simulate examples/experiment1_7am_open_loop.yaml --out results/exp1_open
description: "Experiment 1 (Table 1) at 7am, open loop, DG4-DG8 at unity power factor"
network: benchmark
hour: 7am
duration_s: 800
sample_s: 1.0

plant:
  step_s: 0.02                 # implicit trapezoidal step (s)
  load_model: {z_p: 0.0, i_p: 1.0, z_q: 1.0, i_q: 0.0}   # P constant current, Q constant impedance
  tap_operating_time_s: 5.0

initial:
  tap: -3                      # assumptions.toml default
  pf: {DG4: 1.0, DG5: 1.0, DG6: 1.0, DG7: 1.0, DG8: 1.0}

events:                        # Table 1
  - {t: 20,  type: load_scale, load: N32.2, factor: 1.5}   # +50 % P and Q
  - {t: 100, type: dg_power,   dg: DG2,     p_mw: 1.75}    # active-power step to 1.75 MW
  - {t: 150, type: load_scale, load: N08,   factor: 2.0}   # +100 %
  - {t: 200, type: dg_power,   dg: DG5,     p_mw: 3.75}
  - {t: 300, type: load_scale, load: N16,   factor: 0.5}   # -50 %
  - {t: 600, type: dg_power,   dg: DG8,     p_mw: 3.0}
