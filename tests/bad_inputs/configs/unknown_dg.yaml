manipulated_dgs: [DG14, DG99]
