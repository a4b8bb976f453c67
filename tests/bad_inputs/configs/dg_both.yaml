manipulated_dgs: [DG14]
measured_disturbance_dgs: [DG14]
