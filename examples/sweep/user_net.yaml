# One sweep for any net: run it with --net (a JSON file, simbench:CODE, pandapower:NAME), e.g.
#   mvmpc sweep examples/sweep/user_net.yaml --net examples/case33bw/net.json --out sweep_33bw
#   mvmpc sweep examples/sweep/user_net.yaml --net simbench:1-MV-rural--0-sw --out sweep_rural
# The control set-up is the automatic one of compare --net (or --config FILE.yaml); dg: auto is
# every manipulated DG (final_pu: a fraction of the drawn DG's rating), load: auto the 5
# largest loads by P. operating_points: base is the net as
# loaded; a SimBench net also offers its study cases (hL, n1, hW, hPV, lW, lPV).
# strategies: auto is the default set of compare --net (no plant identification); name an
# identified-model MPC (mpc_exact, mpc_q_best, ...) to add it (identified once at base).
name: user_net
description: random DG steps and load scalings on a user's net, paired across strategies
seed: 7
n_samples: 10
duration_s: 300
operating_points: [base]
strategies: [auto]
plant: quasi_static
disturbances:
  - name: dg
    kind: dg_step
    dg: auto
    final_pu: {uniform: [0.1, 0.95]}
    t_s: {uniform: [30, 200]}
  - name: load
    kind: load_scale
    load: auto
    factor: {normal: [1.0, 0.4], min: 0.2, max: 2.0}
    t_s: {uniform: [20, 250]}
