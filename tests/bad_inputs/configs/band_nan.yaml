band_pu: [.nan, 1.05]
