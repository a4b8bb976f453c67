controlled_buses: []
