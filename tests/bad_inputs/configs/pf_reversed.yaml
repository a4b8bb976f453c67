pf_min: 0.95
pf_max: 0.9
