hour: 7am
duration_s: 10
events:
  - {t: 1, type: load_scale, load: N99, factor: 2}
