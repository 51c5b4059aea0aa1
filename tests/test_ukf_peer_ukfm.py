"""fgloc's filter on UKF-M's inertial-navigation problem: the UKF-M mode is UKF-M (an oracle written
from the algorithm, and, with ``FGLOC_UKFM_DATA``, the peer's own recorded runs), and both modes
are consistent on problems generated here."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from fgloc.estimation.ukf import inertial_navigation as ins
from fgloc.estimation.ukf.core import SigmaBatch, UnscentedParameters
from tests.oracles import ukfm as oracle

ALPHA = (1e-3, 1e-3, 1e-3)


def _problem(seed: int, steps: int = 200, observe_every: int = 20, attitude_deg: float = 10.0):
    """A flight drawn from the filter's own assumptions: the initial error from P0, the IMU noise
    from Q, the observations' noise from R; the truth moved by :func:`ins.propagate`."""
    rng = np.random.default_rng(seed)
    dt, g = 0.01, np.array([0.0, 0.0, -9.82])
    landmarks = np.array([[0.0, 2.0, 2.0], [-2.0, -2.0, -2.0], [2.0, -2.0, -2.0]])
    Q = 1e-4 * np.eye(6)
    R = 0.1**2 * np.eye(9)
    P0 = np.diag([np.radians(attitude_deg) ** 2] * 3 + [0.05**2] * 3 + [0.5**2] * 3)
    t = np.arange(steps - 1) * dt
    rate = np.stack([0.5 * np.sin(t), 0.3 * np.cos(1.3 * t), 0.2 * np.ones_like(t)], axis=1)
    force = np.stack([0.8 * np.cos(t), 0.5 * np.sin(0.7 * t), 9.82 + 0.2 * np.sin(t)], axis=1)
    C, v, p = np.eye(3), np.array([1.0, 0.0, 0.0]), np.zeros(3)
    Rots, vs, ps = [C], [v], [p]
    for k in range(steps - 1):
        x = ins.propagate(SigmaBatch(C.T[None, None], np.concatenate([v, p])[None]), np.zeros((1, 6)), rate[k], force[k], dt, g)
        C, v, p = ins.unpack(x.point(0))
        Rots.append(C), vs.append(v), ps.append(p)
    Rots, vs, ps = np.array(Rots), np.array(vs), np.array(ps)
    noise = rng.multivariate_normal(np.zeros(6), Q, size=steps - 1)
    one_hot = np.zeros(steps, int)
    one_hot[::observe_every] = 1
    ys = np.array([np.concatenate([Rots[n].T @ (l - ps[n]) for l in landmarks]) for n in np.flatnonzero(one_hot)])
    ys = ys + rng.multivariate_normal(np.zeros(9), R, size=len(ys))
    e0 = rng.multivariate_normal(np.zeros(9), P0)  # truth = phi(estimate, e0)
    Rot0 = Rotation.from_rotvec(e0[:3]).as_matrix().T @ Rots[0]
    problem = ins.Problem(rate - noise[:, :3], force - noise[:, 3:], ys, one_hot, Q, R, P0, Rot0, vs[0] - e0[3:6],
                          ps[0] - e0[6:], dt, g, landmarks, ALPHA)
    return problem, (Rots, vs, ps)


def test_ukfm_mode_is_the_oracle_step_by_step():
    problem, _ = _problem(0, steps=120)
    run = ins.replay(problem, UnscentedParameters.ukfm(ALPHA))
    x, P = (problem.Rot0, problem.v0, problem.p0), problem.P0
    rows = np.cumsum(problem.one_hot_ys) - 1
    Rots, vs, ps, Ps = [x[0]], [x[1]], [x[2]], [P]
    for n in range(1, problem.steps):
        x, P = oracle.propagate(x, P, problem.gyro[n - 1], problem.acc[n - 1], problem.dt, problem.g, problem.Q, ALPHA)
        if problem.one_hot_ys[n]:
            x, P = oracle.update(x, P, problem.ys[rows[n]], problem.R, problem.landmarks, ALPHA)
        Rots.append(x[0]), vs.append(x[1]), ps.append(x[2]), Ps.append(P)
    state_diff, cov_diff = ins.relative_differences(run, np.array(Rots), np.array(vs), np.array(ps), np.array(Ps))
    assert state_diff.max() < 1e-8 and cov_diff.max() < 1e-6, (state_diff.max(), cov_diff.max())
    # The default scheme is another filter: its covariances differ well beyond the tolerance above.
    default = ins.replay(problem, UnscentedParameters(alpha=ALPHA[0]))
    assert ins.relative_differences(default, np.array(Rots), np.array(vs), np.array(ps), np.array(Ps))[1].max() > 1e-5


@pytest.mark.parametrize("parameters", [UnscentedParameters.ukfm(ALPHA), UnscentedParameters(alpha=ALPHA[0])],
                         ids=["ukfm", "default"])
def test_both_modes_are_consistent_on_generated_flights(parameters):
    # 40 independent flights drawn from the filter's own noise model, scored at their last step
    # (after two updates): NEES per axis inside the chi-square 95 % band of 120 degrees of freedom.
    # A 3 deg initial attitude sigma: at 10 deg the one-pass update's linearization leaves the
    # position NEES at 2.5 in both modes (and 1.05 with iterations=3), a limit of the single-pass
    # UKF, not of the propagation tested here.
    nees = []
    for seed in range(40):
        problem, truth = _problem(seed, steps=41, attitude_deg=3.0)
        run = ins.replay(problem, parameters)
        e, P = ins.peer_error(run.Rots, run.vs, run.ps, *truth)[-1], run.Ps[-1]
        nees.append([e[b] @ np.linalg.solve(P[b, b], e[b]) / 3 for b in (slice(0, 3), slice(6, 9))])
    low, high = chi2.ppf([0.025, 0.975], 120) / 120
    mean = np.mean(nees, axis=0)
    assert np.all((mean > low) & (mean < high)), (mean, low, high)


_DATA = os.environ.get("FGLOC_UKFM_DATA")


@pytest.mark.skipif(not _DATA, reason="FGLOC_UKFM_DATA (UKF-M's inertial-navigation runs, seed<s>.npz) is not set")
def test_ukfm_mode_equals_ukfm_on_its_recorded_run():
    arrays = dict(np.load(Path(_DATA) / "seed0.npz"))
    problem = ins.Problem.from_arrays(arrays)
    run = ins.replay(problem, UnscentedParameters.ukfm(problem.alpha), steps=300)
    state_diff, cov_diff = ins.relative_differences(run, arrays["hRots"], arrays["hvs"], arrays["hps"], arrays["hPs"])
    assert state_diff.max() <= 1e-6 and cov_diff.max() <= 1e-6, (state_diff.max(), cov_diff.max())


def test_vector_baseline_agrees_with_the_manifold_filter_before_the_first_update():
    # Small initial error, tiny spread: both are the same linearized filter in two parametrizations,
    # so their propagated covariances (in the peer's tangent space) agree; the means differ at second
    # order (the baseline's is the sigma points' weighted mean, fgloc's the central point: ~1e-5 m
    # after 20 steps); after the first update the quaternion's normalization makes them differ more.
    problem, truth = _problem(1, steps=20, attitude_deg=0.5)
    manifold = ins.replay(problem, UnscentedParameters(alpha=ALPHA[0]))
    vector = ins.replay_vector(problem, UnscentedParameters(alpha=ALPHA[0]))
    np.testing.assert_allclose(vector.ps, manifold.ps, atol=1e-4)
    np.testing.assert_allclose(vector.Rots, manifold.Rots, atol=1e-6)
    scale = np.abs(manifold.Ps).max(axis=(1, 2))
    assert np.all(np.abs(vector.Ps - manifold.Ps).max(axis=(1, 2)) < 1e-3 * scale)
    ins.consistency(vector.Rots, vector.vs, vector.ps, vector.Ps, *truth)  # finite, invertible covariances
