band_pu: [low, 1.05]
