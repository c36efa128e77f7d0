"""Simulators: pure, jittable worlds with no learning code. Each is also a gymnax
environment of the protocol they share (`robot.RobotEnvironment`)."""
