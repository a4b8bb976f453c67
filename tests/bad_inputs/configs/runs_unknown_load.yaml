runs:
  - name: r1
    duration_s: 800
    events:
      - {t: 10, type: load_scale, load: L99, factor: 2}
