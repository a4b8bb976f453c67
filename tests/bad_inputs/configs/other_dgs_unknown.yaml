other_dgs: droop
