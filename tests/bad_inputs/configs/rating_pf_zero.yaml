dg_rating: {power_factor: 0}
