horizons: {prediction_horizon: 100}
