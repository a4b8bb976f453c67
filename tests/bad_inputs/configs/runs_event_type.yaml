runs:
  - name: r1
    duration_s: 800
    events:
      - {t: 10, type: earthquake}
