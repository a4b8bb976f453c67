# The smallest useful scenario: the benchmark at 7am for 30 s, one load step and one power-factor
# reference change.  mvmpc simulate examples/minimal.yaml --out results/minimal
hour: 7am
duration_s: 30
initial:
  pf: {DG5: 1.0}               # DG5 starts in power-factor mode at unity
events:
  - {t: 5,  type: load_scale,   load: N08, factor: 1.5}
  - {t: 10, type: dg_reference, dg: DG5,   pf: 0.9}
