"""Recursive least squares, regression rows and the excitation (numpy level, fast)."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from models import arm, rls

THETA_TRUE = np.array([1.0, 1.0, 1.0, 3.0, 3.0])


def synthetic(n, rng, theta=THETA_TRUE, noise=0.0):
    Y = rng.normal(size=(n, 2, 5))
    tau = np.einsum("kij,j->ki", Y, theta) + noise * rng.normal(size=(n, 2))
    return Y, tau


# --- the estimator -------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_noise_free_data_pins_theta_in_three_steps(seed):
    rng = np.random.default_rng(seed)
    Y, tau = synthetic(30, rng)
    h = rls.run_rls(Y, tau, rng.uniform(0, 5, 5), theta_true=THETA_TRUE)
    assert h.steps_to(1e-8) == 3                  # 6 equations for 5 unknowns
    assert h.residual[2] > 1e-3                   # ... and not before
    np.testing.assert_allclose(h.final_theta, THETA_TRUE, atol=1e-12)
    assert h.theta_error[-1] < 1e-12
    assert h.theta.shape == (31, 5) and h.error.shape == (30,) and h.residual.shape == (31,)


def test_matches_regularised_batch_least_squares():
    """lambda = 1: RLS is exactly argmin |tau - Y W|^2 + |W - W0|^2 / p0."""
    rng = np.random.default_rng(10)
    Y, tau = synthetic(40, rng, noise=0.3)
    W0, p0 = rng.normal(size=5), 0.7
    h = rls.run_rls(Y, tau, W0, p0=p0)
    A, b = Y.reshape(-1, 5), tau.reshape(-1)
    batch = np.linalg.solve(A.T @ A + np.eye(5) / p0, A.T @ b + W0 / p0)
    np.testing.assert_allclose(h.final_theta, batch, rtol=1e-10, atol=1e-12)


def test_forgetting_factor_matches_exponentially_weighted_least_squares():
    rng = np.random.default_rng(11)
    n, lam, p0 = 25, 0.9, 2.0
    Y, tau = synthetic(n, rng, noise=0.2)
    W0 = rng.normal(size=5)
    h = rls.run_rls(Y, tau, W0, p0=p0, forgetting=lam)
    w = lam ** (n - 1 - np.arange(n))                      # newest sample weight 1
    A = np.einsum("k,kij,kil->jl", w, Y, Y) + lam**n * np.eye(5) / p0
    b = np.einsum("k,kij,ki->j", w, Y, tau) + lam**n * W0 / p0
    np.testing.assert_allclose(h.final_theta, np.linalg.solve(A, b), rtol=1e-9, atol=1e-12)


def test_forgetting_tracks_a_parameter_change_that_plain_rls_averages():
    rng = np.random.default_rng(12)
    later = THETA_TRUE * 1.5
    Y1, t1 = synthetic(100, rng, THETA_TRUE, noise=0.01)
    Y2, t2 = synthetic(100, rng, later, noise=0.01)
    Y, tau = np.concatenate([Y1, Y2]), np.concatenate([t1, t2])
    forget = rls.run_rls(Y, tau, np.zeros(5), forgetting=0.9).final_theta
    plain = rls.run_rls(Y, tau, np.zeros(5)).final_theta
    assert np.abs(forget - later).max() < 0.02
    assert np.abs(plain - later).max() > 0.2


def test_covariance_stays_symmetric_positive_definite_with_a_huge_prior():
    rng = np.random.default_rng(13)
    est = rls.RecursiveLeastSquares(np.zeros(5), p0=rls.P0_DEFAULT)
    for Yk, tk in zip(*synthetic(50, rng, noise=0.1)):
        est.update(Yk, tk)
    np.testing.assert_array_equal(est.P, est.P.T)
    assert np.linalg.eigvalsh(est.P).min() > 0


def test_steps_to():
    h = rls.RLSHistory(np.zeros((5, 5)), np.zeros(4), np.array([1.0, 1e-9, 1.0, 1e-9, 1e-10]))
    assert h.steps_to(1e-8) == 3                   # must *stay* below
    assert h.steps_to(10.0) == 0
    assert h.steps_to(1e-11) is None


@pytest.mark.parametrize("kw, match", [
    (dict(forgetting=0.0), r"forgetting factor 0.0 must lie in \(0, 1\]; use 1.0 for no forgetting"),
    (dict(forgetting=1.5), r"forgetting factor 1.5 must lie in \(0, 1\]"),
    (dict(p0=0.0), r"initial covariance scale p0=0.0 must be positive"),
])
def test_bad_settings_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        rls.RecursiveLeastSquares(np.zeros(5), **kw)


def test_mismatched_shapes_are_refused():
    Y, tau = synthetic(4, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"run_rls: Y has shape \(4, 2, 5\) and tau \(3, 2\)"):
        rls.run_rls(Y, tau[:3], np.zeros(5))
    q = np.zeros((4, 2))
    with pytest.raises(ValueError, match=r"regression_rows: ddq has shape \(4, 3\), expected \(N, 2\)"):
        rls.regression_rows(q, q, np.zeros((4, 3)), q)


# --- regression rows ---------------------------------------------------------------
def test_regression_rows_are_the_regressor_per_sample_and_reproduce_the_dynamics():
    rng = np.random.default_rng(20)
    q, dq, ddq = rng.normal(size=(3, 7, 2))
    m1, m2, l1, l2, g = 2.3, 0.7, 1.1, 0.8, 9.7
    th = np.array(arm.theta(m1, m2, l1, l2)).ravel()
    sq, sdq, sddq = (ca.SX.sym(n, 2) for n in ("q", "dq", "ddq"))
    inv = ca.Function("inv", [sq, sdq, sddq], [arm.inverse_dynamics(sq, sdq, sddq, m1, m2, l1, l2, g)])
    tau = np.array([np.array(inv(q[k], dq[k], ddq[k])).ravel() for k in range(7)])
    Y, tau_out = rls.regression_rows(q, dq, ddq, tau, g)
    assert Y.shape == (7, 2, 5)
    np.testing.assert_array_equal(tau_out, tau)
    for k in range(7):
        single = np.array(ca.DM(arm.regressor(ca.DM(q[k]), ca.DM(dq[k]), ca.DM(dq[k]), ca.DM(ddq[k]), g)))
        np.testing.assert_allclose(Y[k], single, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(Y[k] @ th, tau[k], rtol=1e-12, atol=1e-12)


# --- excitation ----------------------------------------------------------------------
def test_excitation_is_pd_tracking_of_a_reproducible_multisine():
    ph = rls.excitation_phases(5)
    np.testing.assert_array_equal(ph[1], rls.excitation_phases(5)[1])
    assert not np.allclose(ph[1], rls.excitation_phases(6)[1])
    t, h = 1.234, 1e-6
    r, dr = rls.excitation_reference(t, ph)
    r_lo, r_hi = rls.excitation_reference(t - h, ph)[0], rls.excitation_reference(t + h, ph)[0]
    np.testing.assert_allclose(dr, (r_hi - r_lo) / (2 * h), rtol=1e-7)
    q, dq = np.array([-1.0, 0.3]), np.array([0.2, -0.5])
    kp, kv = (np.array(g) for g in rls.EXCITATION_GAINS)
    np.testing.assert_allclose(rls.excitation_torque(t, q, dq, ph), kp * (r - q) + kv * (dr - dq))
    # around the hanging posture, within the multisine's amplitude
    amp = [sum(A for A, _ in rls.EXCITATION[j]) for j in (1, 2)]
    ts = np.linspace(0, 60, 601)
    refs = np.array([rls.excitation_reference(tt, ph)[0] for tt in ts])
    assert np.all(np.abs(refs - np.array(rls.REST)) <= np.array(amp) + 1e-12)
    assert refs[:, 0].mean() == pytest.approx(-math.pi / 2, abs=0.2)
