manipulated_dgs: [DG14, DG14]
