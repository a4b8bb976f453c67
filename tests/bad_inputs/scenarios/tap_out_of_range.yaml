hour: 7am
duration_s: 10
initial: {tap: 9}
