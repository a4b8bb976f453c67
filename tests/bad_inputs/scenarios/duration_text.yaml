hour: 7am
duration_s: ten
