pf_min: 0.8
pf_min: 0.7
