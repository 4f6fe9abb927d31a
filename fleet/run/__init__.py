"""Running a fleet: the supervisor (`fleet up`) and the in-process loop."""
