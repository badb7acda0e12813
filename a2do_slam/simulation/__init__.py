"""The simulator: vehicle motion with an exact IMU (and, later, the town, sensors, degradations)."""
