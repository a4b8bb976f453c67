runs:
  - name: r1
    duration_s: 800
    events:
      - {t: 10, type: dg_power, dg: DG99, p_mw: 1}
