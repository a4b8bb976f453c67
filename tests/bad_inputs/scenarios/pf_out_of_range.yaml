hour: 7am
duration_s: 10
initial: {pf: {DG5: 1.5}}
