hour: 7am
duration_s: 10
speed: fast
