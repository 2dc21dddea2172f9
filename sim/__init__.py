"""The simulated world: rooms, the robot's true pose, acoustics and noise.

Nothing here imports roomhear code: the simulator is the ground truth the
estimator is measured against, so it must not share the estimator's logic.
"""
