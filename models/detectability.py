"""The detectability floor: the smallest sensor bias the noise and the arm model allow to be seen.

A detector is weak when it misses a fault that the data show; a fault is
*physically* out of reach when no detector could see it in the data. For a
bias on channel ``j`` this module computes the second number, so a reader of
the campaign's detection-against-size curves can tell the two apart.

Derivation
----------
Along the nominal (fault-free) trajectory of a lap, the data available at
each sample are the six channels ``z = x_1..6 + noise`` (``x = [q, q', q'']``,
noise stds ``sigma``), the commanded torque through the torque balance
``tau = M(q) q'' + C(q, q') q' + G(q) - d`` (:func:`models.observer.torque_balance`,
from :mod:`models.arm`; ``d`` an unknown, slowly varying disturbance; the
balance holds to ``sigma_tau``), and the kinematics between samples
(:func:`models.observer.transition_matrix`: constant jerk with std
``sigma_jerk``, by default the RMS change of the nominal acceleration per
sample after ``start``, divided by ``Ts``: the trajectory's own variation
treated as unknown). Linearised along the nominal trajectory this is a linear Gaussian
model, and a Kalman filter on it is the optimal estimator.

A bias ``b`` on channel ``j`` starting at sample ``k0`` is a ninth state,
constant, unknown (prior std ``1e4 sigma_j``), entering ``z_j`` only. The
filter runs with every channel and the torque balance from the start of the
lap without it (the state is known as well as the fault-free data allow),
then with it from ``k0``; after ``window`` samples its posterior variance
``P_bb`` is the smallest variance any unbiased estimate of ``b`` from those
data can have (the Cramer-Rao bound of this model). A test that declares a
fault when ``|b_hat| > z_a sqrt(P_bb)`` has a false-alarm probability ``alpha``
per decision over the six channels (``z_a`` the normal ``1 - alpha / 12``
quantile: two-sided, Bonferroni over six), and detects a bias ``b`` with
probability ``power`` when ``|b| >= (z_a + z_power) sqrt(P_bb)``. That size is
the floor: below it no detector reaches ``power`` within ``window`` samples at
that false-alarm rate, whatever its design; above it one can.

The floor depends on where on the lap the fault starts (the torque balance
ties q1 to the gravity torque more or less strongly as the arm moves): it is
computed for onsets every ``step`` samples from ``start`` on and reported as
its median and range per channel.

Drifts
------
A drift of rate ``s`` on channel ``j`` from sample ``k0`` adds ``s (t_k - t_k0)``
to ``z_j``: the same filter with the rate as the ninth state (its regressor
``t_k - t_k0``) gives after ``m`` samples the smallest variance ``P_ss(m)`` of
any unbiased estimate of the rate. The earliest detection any test can make at
``alpha`` and ``power`` is the first ``m`` with ``s >= (z_a + z_power)
sqrt(P_ss(m))`` (:func:`drift_floor`), the drift then ``s m Ts`` in size. It
assumes the onset known: a test that must also find it can only be later. Set
beside the sample where the drift becomes *visible* (``k`` noise stds, as
``workflows/evaluate.py`` counts it), it says whether a detector's late
detection of a drift is its own or the data's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np
from scipy import stats

from models import arm, observer

NX = observer.NX
NZ = observer.NZ
#: Defaults: decision window (samples; 50 ms, the delay target), false-alarm probability per
#: decision, detection probability, torque-balance std (N.m, fdi_model's sigma_tau), disturbance
#: random walk per sample (N.m) and its prior std, first onset (s), onset spacing (samples).
WINDOW = 5
ALPHA = 1e-3
POWER = 0.9
SIGMA_TAU = 0.05
SIGMA_D = 1e-3
D_STD0 = 5.0
START = 0.5
STEP = 10


@dataclass
class _Settings:
    """What a floor was computed with (its fields come first), and its JSON form."""

    alpha: float
    power: float
    factor: float
    sigma: np.ndarray
    sigma_tau: float
    sigma_jerk: float
    sigma_d: float
    ts: float

    def to_dict(self) -> dict:
        """Plain values (``floor.json``, ``drift_floor.json``); NaN (a drift not detectable within
        the horizon) as None, so that the JSON is strict."""
        def plain(v):
            if isinstance(v, list):
                return [plain(x) for x in v]
            return None if isinstance(v, float) and np.isnan(v) else v
        return {k: (plain(v.tolist()) if isinstance(v, np.ndarray) else v) for k, v in vars(self).items()}

    @classmethod
    def from_dict(cls, d: dict):
        """The floor back from :meth:`to_dict`'s values."""
        return cls(**{k: (np.asarray(v, float) if isinstance(v, list) else v) for k, v in d.items()})


@dataclass
class Floor(_Settings):
    """Detectability floor of a bias on each channel (see the module docstring).

    Attributes
    ----------
    bias : ndarray (6,)
        Median floor over the onsets, channel units.
    bias_noise : ndarray (6,)
        The same in noise stds of each channel.
    low, high : ndarray (6,)
        Smallest and largest floor over the onsets, noise stds.
    onsets : ndarray
        Onset times (s).
    sd : ndarray (n_onsets, 6)
        ``sqrt(P_bb)`` after ``window`` samples, channel units.
    window, alpha, power, factor, sigma, sigma_tau, sigma_jerk, sigma_d, ts :
        The settings (``factor = z_a + z_power``).
    """

    bias: np.ndarray
    bias_noise: np.ndarray
    low: np.ndarray
    high: np.ndarray
    onsets: np.ndarray
    sd: np.ndarray
    window: int


def _torque_jacobian(model):
    x = ca.SX.sym("x", NX)
    h = observer.torque_balance(x, *model)
    return ca.Function("H_tau", [x], [ca.jacobian(h, x)])


def _update(P, H, R):
    """Covariance after a (vector) measurement update with Jacobian H and noise covariance R."""
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    P = P - K @ H @ P
    return 0.5 * (P + P.T)


class _Filter(NamedTuple):
    """The fault-free filter along a trajectory (:func:`_fault_free`)."""

    F: np.ndarray
    Q: np.ndarray
    H: list
    R: np.ndarray
    posterior: list
    ts: float
    sigma_jerk: float


def _fault_free(t, x, sigma, sigma_tau, sigma_jerk, sigma_d, start, model) -> _Filter:
    """The fault-free filter along the trajectory: its matrices and its posterior covariances."""
    n = len(t)
    ts = float(np.median(np.diff(t)))
    if model is None:
        model = tuple(arm.NOMINAL[k] for k in ("m1", "m2", "l1", "l2", "g"))
    if sigma_jerk is None:                         # the acceleration's own change per sample, after start
        a = x[t >= start - 1e-9, 4:6]
        sigma_jerk = float(np.sqrt(np.mean(np.diff(a, axis=0) ** 2)) / ts)
    F, Gj = (np.array(ca.DM(m)) for m in observer.transition_matrix(ts))
    Q = sigma_jerk**2 * Gj @ Gj.T
    Q[6, 6] += sigma_d**2
    Q[7, 7] += sigma_d**2
    H_tau = _torque_jacobian(model)
    Hz = np.hstack([np.eye(NZ), np.zeros((NZ, NX - NZ))])
    R = np.diag(np.concatenate([sigma**2, [sigma_tau**2] * 2]))
    state = np.concatenate([x, np.zeros((n, 2))], axis=1)
    H = [np.vstack([Hz, np.array(H_tau(state[k]))]) for k in range(n)]
    # every channel and the torque balance from the first sample
    P = np.diag(np.concatenate([(10 * sigma) ** 2, [D_STD0**2] * 2]))
    posterior = []
    for k in range(n):
        if k:
            P = F @ P @ F.T + Q
        P = _update(P, H[k], R)
        posterior.append(P)
    return _Filter(F, Q, H, R, posterior, ts, sigma_jerk)


def _fault_sd(filt, k0, j, shape, samples, prior_sd, enough=None):
    """Posterior std of a fault's size on channel ``j`` from onset ``k0``, after each of
    ``samples`` samples: the fault adds ``size * shape(m)`` to ``z_j`` at the m-th sample
    (m = 0 at the onset), ``size`` a constant unknown with prior std ``prior_sd``. Stops
    early at the first std for which ``enough(sd)`` is true."""
    F, Q, H, R, posterior = filt.F, filt.Q, filt.H, filt.R, filt.posterior
    Fa = np.eye(NX + 1)
    Fa[:NX, :NX] = F
    Qa = np.zeros((NX + 1, NX + 1))
    Qa[:NX, :NX] = Q
    P = np.zeros((NX + 1, NX + 1))
    P[:NX, :NX] = posterior[k0 - 1]
    P[NX, NX] = prior_sd**2
    sd = []
    for m, k in enumerate(range(k0, k0 + samples)):
        P = Fa @ P @ Fa.T + Qa
        Ha = np.hstack([H[k], np.zeros((NZ + 2, 1))])
        Ha[j, NX] = shape(m)
        P = _update(P, Ha, R)
        sd.append(np.sqrt(P[NX, NX]))
        if enough is not None and enough(sd[-1]):
            break
    return np.array(sd)


def _factor(alpha, power):
    """``z_a + z_power``: two-sided, Bonferroni over the six channels."""
    return float(stats.norm.ppf(1 - alpha / (2 * NZ)) + stats.norm.ppf(power))


def bias_floor(t, x, tau, sigma, *, window: int = WINDOW, alpha: float = ALPHA, power: float = POWER,
               sigma_tau: float = SIGMA_TAU, sigma_jerk: float | None = None, sigma_d: float = SIGMA_D,
               start: float = START, step: int = STEP, model=None) -> Floor:
    """The floor of a bias on each channel along a nominal trajectory (see the module docstring).

    Parameters
    ----------
    t : array_like (n,)
        Sample instants (s), equally spaced.
    x : array_like (n, 6)
        True ``q[1..2], q'[1..2], q''[1..2]`` at the samples (the sensors' inputs).
    tau : array_like (n, 2)
        Commanded torque at the samples (only its Jacobian-free role: the
        torque balance is linearised at ``x``; ``tau`` fixes nothing else).
    sigma : array_like (6,)
        Noise std of each channel.
    window, alpha, power, sigma_tau, sigma_jerk, sigma_d, start, step :
        See the module docstring; ``sigma_jerk`` None: derived from ``x``.
    model : tuple, optional
        ``(m1, m2, l1, l2, g)``; default :data:`models.arm.NOMINAL`.

    Returns
    -------
    Floor
    """
    t, x, sigma = np.asarray(t, float), np.asarray(x, float), np.asarray(sigma, float)
    filt = _fault_free(t, x, sigma, sigma_tau, sigma_jerk, sigma_d, start, model)
    onsets = [k for k in range(1, len(t) - window + 1, int(step)) if t[k] >= start - 1e-9]
    sd = np.full((len(onsets), NZ), np.nan)
    for i, k0 in enumerate(onsets):
        for j in range(NZ):
            sd[i, j] = _fault_sd(filt, k0, j, lambda m: 1.0, window, 1e4 * sigma[j])[-1]
    factor = _factor(alpha, power)
    floor = factor * sd
    return Floor(bias=np.median(floor, axis=0), bias_noise=np.median(floor / sigma, axis=0),
                 low=np.min(floor / sigma, axis=0), high=np.max(floor / sigma, axis=0),
                 onsets=t[onsets], sd=sd, window=int(window), alpha=float(alpha), power=float(power),
                 factor=factor, sigma=sigma, sigma_tau=float(sigma_tau), sigma_jerk=float(filt.sigma_jerk),
                 sigma_d=float(sigma_d), ts=filt.ts)


@dataclass
class DriftFloor(_Settings):
    """Earliest detection of a drift on each channel (see "Drifts" in the module docstring).

    Attributes
    ----------
    delay : ndarray (6,)
        Median over the onsets of the earliest detection delay (s); ``nan`` where a drift
        of ``rate`` is not detectable within ``horizon``.
    low, high : ndarray (6,)
        Smallest and largest delay over the onsets (s).
    size_noise : ndarray (6,)
        The drift's size at the median delay, noise stds (``rate * delay``).
    onsets : ndarray
        Onset times (s).
    delays : ndarray (n_onsets, 6)
        The delay at each onset (s).
    rate : float
        Drift rate, noise stds per second.
    horizon, alpha, power, factor, sigma, sigma_tau, sigma_jerk, sigma_d, ts :
        The settings.
    """

    delay: np.ndarray
    low: np.ndarray
    high: np.ndarray
    size_noise: np.ndarray
    onsets: np.ndarray
    delays: np.ndarray
    rate: float
    horizon: float


def drift_floor(t, x, tau, sigma, *, rate: float = 10.0, horizon: float = 1.0, onsets=None,
                alpha: float = ALPHA, power: float = POWER, sigma_tau: float = SIGMA_TAU,
                sigma_jerk: float | None = None, sigma_d: float = SIGMA_D, start: float = START,
                step: int = STEP, model=None) -> DriftFloor:
    """The earliest detection of a drift on each channel along a nominal trajectory.

    Parameters
    ----------
    t, x, tau, sigma, alpha, power, sigma_tau, sigma_jerk, sigma_d, start, step, model :
        As :func:`bias_floor`.
    rate : float
        The drift's rate, noise stds of its channel per second (positive).
    horizon : float
        Longest delay looked for (s, rounded up to whole samples); onsets closer than this to
        the lap's end are left out.
    onsets : sequence of float, optional
        Onset times (s) to evaluate (each taken at the first sample at or after it);
        default every ``step`` samples from ``start`` on.

    Returns
    -------
    DriftFloor

    Raises
    ------
    ValueError
        ``rate`` or ``horizon`` not a positive number, or no onset with ``horizon`` left in the lap.
    """
    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"drift_floor: rate={rate!r} must be a positive number of noise stds per second")
    t, x, sigma = np.asarray(t, float), np.asarray(x, float), np.asarray(sigma, float)
    filt = _fault_free(t, x, sigma, sigma_tau, sigma_jerk, sigma_d, start, model)
    ts = filt.ts
    if not (np.isfinite(horizon) and horizon > 0):
        raise ValueError(f"drift_floor: horizon={horizon!r} s must be a positive number of seconds")
    # (every sample that starts within the horizon: a fault shorter than a sample still has one)
    samples = max(1, int(math.ceil(horizon / ts - 1e-9)))
    last = len(t) - samples
    if onsets is None:
        ks = [k for k in range(1, last + 1, int(step)) if t[k] >= start - 1e-9]
    else:
        ks = [int(np.searchsorted(t, o - 1e-9)) for o in onsets]
        ks = [k for k in ks if 1 <= k <= last]
    if not ks:
        raise ValueError(f"drift_floor: no onset leaves {horizon:g} s of the {t[-1] - t[0]:g} s lap; "
                         "pass earlier onsets or a shorter horizon")
    factor = _factor(alpha, power)
    delays = np.full((len(ks), NZ), np.nan)
    for i, k0 in enumerate(ks):
        for j in range(NZ):
            seen = rate * sigma[j] / factor
            sd = _fault_sd(filt, k0, j, lambda m: m * ts, samples + 1, 1e4 * sigma[j], lambda v: v <= seen)
            hit = np.flatnonzero(sd <= seen)
            if hit.size:
                delays[i, j] = hit[0] * ts
    median = np.median(delays, axis=0)
    return DriftFloor(delay=median, low=np.min(delays, axis=0), high=np.max(delays, axis=0),
                      size_noise=rate * median, onsets=t[ks], delays=delays, rate=float(rate),
                      horizon=float(horizon), alpha=float(alpha), power=float(power), factor=factor,
                      sigma=sigma, sigma_tau=float(sigma_tau), sigma_jerk=float(filt.sigma_jerk),
                      sigma_d=float(sigma_d), ts=ts)
