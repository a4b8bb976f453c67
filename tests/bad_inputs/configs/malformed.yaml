band_pu: [0.95
