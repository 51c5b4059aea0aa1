"""The RK4 slung-load integrator: energy without drag, convergence, small-swing period, trailing angle."""

from __future__ import annotations

import dataclasses

import numpy as np

from fgloc.sim.dynamics import BirdSpec, PendulumForcing, equilibrium_direction, integrate_pendulum, swing_angle

G = 9.80665


def _forcing(duration: float, h: float, v_A=None, a_A=None, wind=None) -> PendulumForcing:
    t = np.arange(int(round(duration / h)) * 2 + 1) * h / 2
    zeros = np.zeros((len(t), 3))
    return PendulumForcing(
        0.0,
        h,
        zeros if v_A is None else v_A(t),
        zeros if a_A is None else a_A(t),
        zeros if wind is None else wind(t),
        np.zeros(len(t)),
        np.zeros(len(t)),
    )


def _no_air() -> BirdSpec:
    return dataclasses.replace(BirdSpec(), drag_area=0.0, cross_drag_area=0.0)


def test_energy_is_conserved_without_drag():
    length = 7.0
    u0 = np.array([np.sin(0.3), 0.0, -np.cos(0.3)])
    state = integrate_pendulum(_forcing(20.0, 1e-3), length, _no_air(), u0, 0.0)
    # A conical/planar swing: kinetic plus potential energy per unit mass.
    energy = 0.5 * length**2 * np.sum(state.u_dot**2, axis=1) + G * length * state.u[:, 2]
    assert np.abs(energy - energy[0]).max() < 1e-7 * abs(energy[0])
    assert np.abs(np.linalg.norm(state.u, axis=1) - 1.0).max() < 1e-12


def test_small_swing_period_and_convergence():
    length = 7.0
    u0 = np.array([np.sin(0.02), 0.0, -np.cos(0.02)])
    fine = integrate_pendulum(_forcing(10.6, 5e-4), length, _no_air(), u0, 0.0)
    coarse = integrate_pendulum(_forcing(10.6, 1e-3), length, _no_air(), u0, 0.0)
    assert np.abs(fine.u[::2] - coarse.u).max() < 1e-10
    # Zero crossings of the x swing: half period pi sqrt(l / g).
    x = coarse.u[:, 0]
    crossings = coarse.t[1:][np.sign(x[1:]) != np.sign(x[:-1])]
    half_period = np.mean(np.diff(crossings))
    assert abs(half_period - np.pi * np.sqrt(length / G)) < 2e-3


def test_steady_flight_trails_at_the_drag_angle():
    """Flying at constant speed in still air the bird settles where drag balances gravity."""
    bird = BirdSpec()
    speed = 8.0
    state = integrate_pendulum(
        _forcing(30.0, 1e-3, v_A=lambda t: np.column_stack([np.full_like(t, speed), 0 * t, 0 * t])),
        7.0,
        bird,
        np.array([0.0, 0.0, -1.0]),
        0.0,  # nose East, into the airflow
    )
    k = 0.5 * bird.air_density * bird.drag_area / bird.mass  # axial: the bird weathervanes
    expected = np.arctan(k * speed**2 / G)
    # mean over the last two pendulum periods (the start-up swing is still decaying)
    last = state.t > state.t[-1] - 2 * 2 * np.pi * np.sqrt(7.0 / G)
    assert abs(np.mean(swing_angle(state.u[last])) - expected) < 2e-3
    assert state.u[-1, 0] < 0  # trailing behind (West of) the attach point
    assert abs(np.cos(state.theta[-1])) > 0.999  # heading along the airflow


def test_equilibrium_direction_in_wind():
    u = equilibrium_direction(BirdSpec(), np.array([3.0, 0.0, 0.0]), np.zeros(3))
    assert u[0] > 0 and u[2] < 0 and abs(np.linalg.norm(u) - 1.0) < 1e-12
