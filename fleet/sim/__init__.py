"""The simulator: 2D kinematics, lidar, scenario settings, sim clock, and the
event-driven lockstep loop."""
