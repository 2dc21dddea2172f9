"""Estimation: pure functions from RIRs to TOAs, image sources, walls and the room polygon."""
