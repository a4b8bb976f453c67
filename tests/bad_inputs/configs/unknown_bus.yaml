controlled_buses: [B18, B77]
