"""Car dimensions, shared by the SUMO vehicle type, the collision check and the observation."""

CAR_LENGTH_M = 4.0  # [m] paper
CAR_WIDTH_M = 2.0  # [m] paper
