"""The simulator: 2D kinematics, lidar, scenario settings, sim clock, the event-driven lockstep loop and its process."""
