"""rlmpc-sumo: learning when to drive in intersections (DQN decisions, MPC control, SUMO)."""

__version__ = "0.1.0"
