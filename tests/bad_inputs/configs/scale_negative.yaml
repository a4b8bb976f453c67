operating_point: {loads: -1}
