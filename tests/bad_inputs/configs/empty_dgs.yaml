manipulated_dgs: []
