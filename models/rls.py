"""Offline recursive least squares for the regressor parameters (paper eqs. 7-9).

The paper's "neural network" is the one-layer linear network ``tau = Y W``
with ``W = theta``: its weights are the regressor parameters, trained offline
by recursive least squares on recorded joint motion and torque. Each recorded
sample ``k`` gives two equations (one per joint)::

    tau_k = Y(q_k, q'_k, q'_k, q''_k) theta          (2 equations, 5 unknowns)

and one RLS step processes both at once (block form)::

    K_k     = P_{k-1} Y_k^T (lambda I + Y_k P_{k-1} Y_k^T)^-1
    W_k     = W_{k-1} + K_k (tau_k - Y_k W_{k-1})
    P_k     = (P_{k-1} - K_k Y_k P_{k-1}) / lambda,      P_0 = p0 I

``lambda`` is the forgetting factor (1 = none: the exact least-squares
solution of all samples so far, regularised by ``(W - W_0)^T P_0^-1 (W - W_0)``).
With noise-free data three samples (six equations) determine the five
parameters; the leftover regularisation shrinks as ``1 / p0``.

This module is numpy only; the regression rows come from the CasADi
regressor in :mod:`models.arm`, evaluated on recorded signals.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from models import arm

#: Default initial covariance scale: large enough that the prior's pull
#: (~ 1/p0) is below 1e-8 after a handful of samples, small enough to keep
#: the covariance update well conditioned in double precision.
P0_DEFAULT = 1e12

_Y_FUNCTION = None


def _regressor_function() -> ca.Function:
    """``Y(q, dq, v, a, g)`` from :func:`models.arm.regressor`, compiled once."""
    global _Y_FUNCTION
    if _Y_FUNCTION is None:
        q, dq, v, a = (ca.SX.sym(n, 2) for n in ("q", "dq", "v", "a"))
        g = ca.SX.sym("g")
        _Y_FUNCTION = ca.Function("Y", [q, dq, v, a, g], [arm.regressor(q, dq, v, a, g)])
    return _Y_FUNCTION


def regression_rows(q, dq, ddq, tau, g=arm.NOMINAL["g"]):
    """Regression data ``Y_k``, ``tau_k`` from recorded joint signals.

    Parameters
    ----------
    q, dq, ddq, tau : array_like, shape (N, 2)
        Recorded joint angles, velocities, accelerations and applied torques
        (``tau`` the total torque acting on the arm: actuator plus disturbance).
    g : float
        Gravity used in the regressor.

    Returns
    -------
    Y : ndarray, shape (N, 2, 5)
        ``Y(q_k, q'_k, q'_k, q''_k)`` per sample.
    tau : ndarray, shape (N, 2)

    Raises
    ------
    ValueError
        If the arrays are not all of shape (N, 2).
    """
    arrays = {n: np.asarray(v, float) for n, v in (("q", q), ("dq", dq), ("ddq", ddq), ("tau", tau))}
    n = arrays["q"].shape[0] if arrays["q"].ndim == 2 else -1
    for name, v in arrays.items():
        if v.shape != (n, 2):
            raise ValueError(f"regression_rows: {name} has shape {v.shape}, expected (N, 2) "
                             f"like q {arrays['q'].shape}; pass one row per sample, one column per joint")
    f = _regressor_function().map(n)
    Y = np.array(f(arrays["q"].T, arrays["dq"].T, arrays["dq"].T, arrays["ddq"].T, g))
    # mapped output is 2 x (5 N): sample k occupies columns 5k .. 5k+4
    return Y.reshape(2, n, 5).transpose(1, 0, 2), arrays["tau"]


@dataclass
class RLSHistory:
    """What one RLS pass did, step by step (row 0 = before the first sample).

    Attributes
    ----------
    theta : ndarray, shape (N + 1, 5)
        Estimate after each step.
    error : ndarray, shape (N,)
        A-priori prediction error ``|tau_k - Y_k W_{k-1}|`` of each new sample.
    residual : ndarray, shape (N + 1,)
        RMS residual ``tau - Y W_k`` over *all* samples, per step.
    theta_error : ndarray or None, shape (N + 1,)
        ``|W_k - theta_true|`` when the true parameters were given.
    """

    theta: np.ndarray
    error: np.ndarray
    residual: np.ndarray
    theta_error: np.ndarray | None = None

    @property
    def final_theta(self) -> np.ndarray:
        """Estimate after the last step."""
        return self.theta[-1]

    @property
    def final_residual(self) -> float:
        """RMS residual over all samples at the final estimate."""
        return float(self.residual[-1])

    def steps_to(self, tol: float) -> int | None:
        """First step after which the residual stays below ``tol`` (None if never)."""
        above = np.nonzero(self.residual >= tol)[0]
        if len(above) == 0:
            return 0
        k = int(above[-1]) + 1
        return k if k < len(self.residual) else None


class RecursiveLeastSquares:
    """Block RLS for ``tau = Y W`` (see module doc).

    Parameters
    ----------
    theta0 : array_like, shape (n,)
        Initial estimate ``W_0``.
    p0 : float
        Initial covariance ``P_0 = p0 I`` (confidence in ``W_0`` is ``1 / p0``).
    forgetting : float
        Forgetting factor ``lambda`` in (0, 1]; 1 keeps every sample equally.

    Raises
    ------
    ValueError
        For ``forgetting`` outside (0, 1] or ``p0 <= 0``.
    """

    def __init__(self, theta0, p0: float = P0_DEFAULT, forgetting: float = 1.0):
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"RLS: forgetting factor {forgetting} must lie in (0, 1]; "
                             "use 1.0 for no forgetting")
        if not p0 > 0.0:
            raise ValueError(f"RLS: initial covariance scale p0={p0} must be positive")
        self.theta = np.array(theta0, float)
        self.P = p0 * np.eye(self.theta.size)
        self.forgetting = float(forgetting)

    def update(self, Y, tau) -> float:
        """Process one sample (all its rows at once); return its a-priori error norm.

        Parameters
        ----------
        Y : array_like, shape (m, n)
        tau : array_like, shape (m,)
        """
        Y, tau = np.atleast_2d(np.asarray(Y, float)), np.atleast_1d(np.asarray(tau, float))
        innovation = tau - Y @ self.theta
        PYt = self.P @ Y.T
        S = self.forgetting * np.eye(len(tau)) + Y @ PYt
        K = np.linalg.solve(S, PYt.T).T                      # P Y^T S^-1 (S symmetric)
        self.theta = self.theta + K @ innovation
        # Joseph form: stays symmetric positive definite despite p0 >> 1
        I_KY = np.eye(self.theta.size) - K @ Y
        P = I_KY @ self.P @ I_KY.T + self.forgetting * K @ K.T
        self.P = 0.5 * (P + P.T) / self.forgetting
        return float(np.linalg.norm(innovation))


def run_rls(Y, tau, theta0, p0: float = P0_DEFAULT, forgetting: float = 1.0, theta_true=None):
    """One RLS pass over the samples in order.

    Parameters
    ----------
    Y : array_like, shape (N, m, n)
        Regression rows per sample (see :func:`regression_rows`).
    tau : array_like, shape (N, m)
    theta0 : array_like, shape (n,)
        Initial estimate.
    p0, forgetting : float
        See :class:`RecursiveLeastSquares`.
    theta_true : array_like, optional
        True parameters, to record the parameter error per step.

    Returns
    -------
    RLSHistory
    """
    Y, tau = np.asarray(Y, float), np.asarray(tau, float)
    if Y.ndim != 3 or tau.shape != Y.shape[:2]:
        raise ValueError(f"run_rls: Y has shape {Y.shape} and tau {tau.shape}; expected (N, m, n) "
                         "and (N, m)")
    rls = RecursiveLeastSquares(theta0, p0, forgetting)
    thetas, errors = [rls.theta.copy()], []
    for Yk, tk in zip(Y, tau):
        errors.append(rls.update(Yk, tk))
        thetas.append(rls.theta.copy())
    thetas = np.array(thetas)
    Yflat, tflat = Y.reshape(-1, Y.shape[2]), tau.reshape(-1)
    residual = np.sqrt(np.mean((tflat[None, :] - thetas @ Yflat.T) ** 2, axis=1))
    theta_error = None
    if theta_true is not None:
        theta_error = np.linalg.norm(thetas - np.asarray(theta_true, float)[None, :], axis=1)
    return RLSHistory(thetas, np.array(errors), residual, theta_error)


# --- excitation --------------------------------------------------------------------
#: Rest posture the excitation swings around: hanging straight down (rad).
REST = (-math.pi / 2, 0.0)

#: Joint reference multisine, per joint: (amplitude rad, frequency Hz) pairs.
#: The frequencies are mutually incommensurate (irrational ratios), so the
#: motion never repeats; they span the arm's pendulum modes (about 0.4 and 1 Hz).
EXCITATION = {
    1: ((0.5, 0.21), (0.3, 0.47 * math.sqrt(2)), (0.2, 1.13)),
    2: ((0.6, 0.33), (0.4, 0.59 * math.sqrt(3)), (0.3, 1.57)),
}

#: PD gains of the excitation (N.m/rad, N.m.s/rad): stiff enough to follow the
#: reference, and the damping keeps the arm from running away however long it runs.
EXCITATION_GAINS = ((60.0, 25.0), (8.0, 3.0))


def excitation_phases(seed: int | None = 0) -> dict[int, np.ndarray]:
    """Random phases (rad) of the multisine components, reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    return {j: rng.uniform(0, 2 * math.pi, len(EXCITATION[j])) for j in (1, 2)}


def excitation_reference(t, phases=None):
    """Joint reference of the excitation and its rate at ``t``: ``(r, r')``, each shape (2,).

    ``r_j(t) = REST_j + sum_k A_jk sin(2 pi f_jk t + phi_jk)`` (:data:`EXCITATION`).
    """
    phases = excitation_phases(0) if phases is None else phases
    r, dr = np.array(REST, float), np.zeros(2)
    for j in (1, 2):
        for (A, f), ph in zip(EXCITATION[j], phases[j]):
            w = 2 * math.pi * f
            r[j - 1] += A * math.sin(w * t + ph)
            dr[j - 1] += A * w * math.cos(w * t + ph)
    return r, dr


def excitation_torque(t, q, dq, phases=None):
    """Exciting torque for RLS training: PD tracking of a random joint multisine.

    ``tau = Kp (r(t) - q) + Kv (r'(t) - q')`` with ``r`` the multisine of
    :func:`excitation_reference` around the hanging posture and the gains of
    :data:`EXCITATION_GAINS` (joint 1: 60, 8; joint 2: 25, 3). No gravity
    compensation: the arm sags below the reference, which is fine, the
    regression needs motion, not tracking.

    Why closed loop: an open-loop multisine keeps pumping energy into the
    undamped arm, which sooner or later whirls over the top (seed-dependent);
    the PD damping bounds the motion for any duration and seed while
    inertia, Coriolis and gravity columns of the regressor are all excited
    (measured over 30 s, seeds 0-5, at the nominal masses: joint 1 within
    about +-1.05 rad of hanging, joint 2 within +-1.75 rad, |q1'| < 5 rad/s,
    |q2'| < 12 rad/s, |tau| < 80 N.m). The regression uses the torque actually
    applied, so the feedback does not bias the estimate on noise-free data.

    Parameters
    ----------
    t : float
        Time (s).
    q, dq : array_like, shape (2,)
        Joint angles and velocities (true values, as the test rig sees them).
    phases : dict, optional
        Per-joint phase arrays (see :func:`excitation_phases`); default seed 0.

    Returns
    -------
    ndarray, shape (2,)
        Torque at joints 1 and 2 (N.m).
    """
    r, dr = excitation_reference(t, phases)
    kp, kv = (np.array(g) for g in EXCITATION_GAINS)
    return kp * (r - np.asarray(q, float)) + kv * (dr - np.asarray(dq, float))
