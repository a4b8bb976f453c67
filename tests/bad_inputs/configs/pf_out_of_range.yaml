pf_min: 1.5
