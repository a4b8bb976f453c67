runs:
  - name: r1
    duration_s: 800
    events:
      - {t: 900, type: dg_trip, dg: DG18}
