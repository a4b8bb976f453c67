hour: 7am
duration_s: -5
