"""The tracker: the simulator's stand-in when the robots are real (trajectories from odometry)."""
