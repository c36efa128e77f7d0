"""Simulators: pure, jittable worlds with no learning code."""
