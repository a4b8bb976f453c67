hour: 7am
duration_s: 10
events:
  - {t: 1, type: earthquake}
