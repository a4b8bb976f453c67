horizons: {sampling_time_s: 0}
