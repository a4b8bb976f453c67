hour: 9am
duration_s: 10
