hour: 7am
duration_s: 10
record_buses: [N02, N77]
