# SimBench 1-MV-rural--0-sw with the MV share of the EN 50160 band (docs/networks.md, "Worked
# example 3"): +-5 % on the MV buses leaves the other 5 % to the LV feeders below them. Three of
# the six 1.7-2 MW wind farms are manipulated, the other three are measured disturbances; the 96
# small LV aggregates stay at unity power factor, unmeasured. (Without these two lines the
# automatic choice by sensitivity and rating manipulates 8 DGs and measures 8 more:
# docs/networks.md, "The automatic choices and why".)
description: "SimBench 1-MV-rural--0-sw, MV band +-5 %, three wind farms manipulated"
band_pu: [0.95, 1.05]
manipulated_dgs: ["MV1.101 SGen 1", "MV1.101 MV SGen 2", "MV1.101 MV SGen 8"]
measured_disturbance_dgs: ["MV1.101 MV SGen 3", "MV1.101 MV SGen 4", "MV1.101 MV SGen 7"]
