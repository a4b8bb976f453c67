# mvmpc control configuration for pandapower's CIGRE MV benchmark with PV and wind
# (create_cigre_network_mv(with_der="pv_wind"); write the net with `python examples/make_nets.py`).
# Run:  mvmpc compare --net examples/cigre_mv/net.json --config examples/cigre_mv/config.yaml \
#           --out results/cigre_mv [--quick]
# Every field is optional; docs/networks.md explains each one and the automatic choices.
description: >
  CIGRE MV (20 kV, two feeders) at a light-load, high-DER hour: loads at 25 % of the
  benchmark's peak values, DER installed capacity doubled (wind WKA 7 at 3 MW), a +-5 % MV band.

# A what-if operating point: as shipped the net is at peak load with 1.7 MW of DER, every voltage
# is below 1.0 p.u. and no DG can raise one by absorbing reactive power. At 25 % load with twice
# the DER the wind farm's bus (Bus 7, a feeder end) starts at 1.051 p.u.: just above the band, the
# situation of the paper's N18 at 7am.
operating_point:
  loads: 0.25
  dgs: 2.0

band_pu: [0.95, 1.05]      # the MV share of the +-10 % EN 50160 band when LV hangs off MV

# auto: by voltage sensitivity and rating (docs/networks.md): only the 3 MW wind farm moves a
# voltage by 1 mV with its reactive range among the largest (the PV units are 0.02-0.08 MW);
# the PVs are measured disturbances.
manipulated_dgs: auto
measured_disturbance_dgs: auto
# auto: the DG buses plus the feeder ends (Bus 6, Bus 7, Bus 11, Bus 14).
controlled_buses: auto
# auto: neither HV/MV transformer of this net has a tap changer: tap fixed, no relay.
oltc: auto
# all: every default strategy, the paper's MPC variants included (on a user's net `auto`, the
# default, leaves those out: they need a plant identification; this example studies them)
strategies: all

# auto: the Table-1-like sequence (docs/networks.md): largest load x1.5 at 20 s, ...
runs: auto
