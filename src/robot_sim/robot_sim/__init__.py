"""Unit-mass point robot with bounded acceleration, swept collision and the simulator node."""
