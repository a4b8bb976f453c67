controlled_buses: [B1, B18]
