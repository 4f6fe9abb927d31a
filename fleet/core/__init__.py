"""The pure cores every role shares: maps, footprint and floor, coverage grid,
geometry, kinematics, metrics, run records, the world model, the robot base."""
