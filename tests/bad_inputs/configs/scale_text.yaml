operating_point: {dgs: double}
