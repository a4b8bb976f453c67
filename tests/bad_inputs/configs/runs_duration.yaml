runs:
  - {name: r, duration_s: -3}
