"""Physically based simulation of survey flights: paths, slung-load dynamics, sensors, camera.

``simulate(scenario, seed=None, duration=None, perfect=False, progress=None) -> Simulation`` is the
entry point; ``Simulation.flight`` is what the estimators get, ``Simulation.world`` the ground truth
(shared with the renderer, :mod:`fgloc.sim.render`).
"""

from fgloc.sim.scenarios import Scenario, load_scenario
from fgloc.sim.simulator import TRUTH_CONICS_CSV, Simulation, gnss_position_errors, simulate, write_simulation_files

__all__ = ["Scenario", "Simulation", "TRUTH_CONICS_CSV", "gnss_position_errors", "load_scenario", "simulate", "write_simulation_files"]
