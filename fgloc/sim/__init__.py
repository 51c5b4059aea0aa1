"""Physically based simulation of survey flights: paths, slung-load dynamics, sensors, camera."""
