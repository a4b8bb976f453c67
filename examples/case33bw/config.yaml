# mvmpc control configuration for the IEEE 33-bus feeder (pandapower case33bw) with the four DGs
# that examples/make_nets.py adds (B14, B18, B24, B30) and a 1.03 p.u. sending end.
# Run:  mvmpc compare --net examples/case33bw/net.json --config examples/case33bw/config.yaml \
#           --out results/case33bw [--quick]
description: >
  IEEE 33-bus, 12.66 kV, full load (3.715 MW), four DGs at unity power factor, a +-5 % band;
  the DGs step up (B18 at the end of the main feeder passes 1.05 p.u.) and one trips.

band_pu: [0.95, 1.05]
manipulated_dgs: [DG14, DG18, DG24, DG30]
measured_disturbance_dgs: []      # none: every DG is manipulated
controlled_buses: auto            # B14, B18, B22, B24, B25, B30, B33
oltc: auto                        # the feeder has no transformer: tap fixed, no relay

# all: every default strategy, the paper's MPC variants included (on a user's net `auto`, the
# default, leaves those out: they need a plant identification; this example studies them)
strategies: all

# Two runs in the event syntax of the scenario files (docs/scenarios.md). Powers in MW.
runs:
  - name: dg_rise
    duration_s: 800
    events:
      - {t: 20, type: load_scale, load: L18, factor: 0.5}    # the feeder end lightens
      - {t: 100, type: dg_power, dg: DG18, p_mw: 0.95}       # B18 rises past 1.05 at unity pf
      - {t: 200, type: dg_power, dg: DG14, p_mw: 0.95}
      - {t: 300, type: load_scale, load: L25, factor: 2.0}
      - {t: 600, type: dg_power, dg: DG30, p_mw: 1.33}
  - name: dg_trip
    duration_s: 800
    events:
      - {t: 20, type: dg_power, dg: DG18, p_mw: 0.95}
      - {t: 200, type: dg_trip, dg: DG24}                    # the largest DG is lost
      - {t: 300, type: load_scale, load: L30, factor: 1.5}
      - {t: 500, type: dg_reconnect, dg: DG24}
