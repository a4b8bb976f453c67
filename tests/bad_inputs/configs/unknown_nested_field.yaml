horizons: {N: 10}
