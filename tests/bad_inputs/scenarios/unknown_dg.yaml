hour: 7am
duration_s: 10
initial: {pf: {DG9: 0.9}}
