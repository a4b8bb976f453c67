bandwidth: 0.1
