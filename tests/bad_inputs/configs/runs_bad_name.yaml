runs:
  - {name: a/b, duration_s: 10}
