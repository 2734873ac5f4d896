"""Offline fitting of the paper's PCA parity-space detector, and its online numpy twin.

Fitting, from fault-free runs ``Z`` (each n x m)
-----------------------------------------------
1. normalise each channel by its mean and standard deviation,
   ``zn = (z - mean) / scale``;
2. with ``lags = L`` (dynamic PCA; 0 = the paper) stack each sample with its
   ``L`` predecessors of the same run, ``x = [zn(k), zn(k-1), ..., zn(k-L)]``
   (``m (L + 1)`` entries; a run gives ``n - L`` rows);
3. eigen-decompose the covariance ``R`` of ``x`` (for ``L = 0`` the correlation
   matrix of the channels), eigenvalues in descending order, each
   eigenvector's largest entry made positive (so a fit is reproducible to the
   sign);
4. keep ``dp`` principal components ``P``; the others are the residual
   loadings, the parity matrix ``V`` (``V^T V = I``, ``P^T V = 0``);
5. ``p = V^T x`` has nominal covariance ``S = V^T R V`` (the residual
   eigenvalues on the diagonal when fitted from the same data);
6. limits at level ``alpha`` (:func:`fit`), or the ``1 - far`` quantiles of
   the statistics on held-out fault-free runs (:func:`calibrate`).

Statistics, per sample (:func:`statistics`)
--------------------------------------------
* ``T = p^T S^-1 p``, the whitened parity statistic (chi-square with
  ``r = m (L + 1) - dp`` degrees of freedom for Gaussian data);
* ``Q = p^T p = |x - P P^T x|^2``, the squared prediction error: the paper's
  literal, *unwhitened* parity statistic equals ``Q`` here, because ``V`` is
  orthonormal and spans the residual space;
* isolation: a fault on channel k moves ``x`` along ``xi_k`` (channel k in
  every lag block; for ``L = 0`` the unit vector), i.e. ``p`` along
  ``u_k = V^T xi_k`` (``v_k``, the k-th row of V, for ``L = 0``).
  ``DF_k = (u_k^T S^-1 p)^2 / (u_k^T S^-1 u_k)`` is the generalised likelihood
  ratio of a fault of unknown size along channel k and equally its
  reconstruction-based contribution (Alcala & Qin): the fault size estimate
  ``f_k = u_k^T S^-1 p / u_k^T S^-1 u_k`` (normalised units) is the shift of
  ``zn_k`` that minimises ``T``, and ``T`` drops by exactly ``DF_k``;
* ``T1 = T - max_k DF_k``: what is left after the best single-channel
  reconstruction; above ``T1_limit`` one channel does not explain the alarm.
  ``T1_limit`` is the chi-square(r - 1) quantile: under a fault on channel k
  alone (or none), ``T - DF_k`` is chi-square(r - 1) and ``T1`` is smaller, so
  a single fault is taken for more in at most a share ``alpha`` of its samples;
* ``T2 = T - max_(i<j) DF_ij``, ``DF_ij`` the same contribution of the pair
  ``(i, j)``; a pair explains the alarm when ``T2 <= T2_limit``
  (chi-square(r - 2), by the same argument; needs ``r >= 3``, else
  ``T2_limit < 0`` disables it).

Online (:func:`monitor`, the numpy twin of the ``fdi_pca`` block)
-----------------------------------------------------------------
``alarm = T > T_limit`` (not before ``holdoff`` s, nor before ``L`` samples
of history exist); ``sensor = argmax_k DF_k``; ``faulty`` = ``{sensor}``, or
the best pair when one channel does not explain the alarm and the pair does.
Accommodation (``zhat``) replaces channel ``sensor`` by its reconstruction
``z_k - scale_k f_k`` only when it is safe: the same channel has been
isolated for ``confirm`` consecutive samples, the reconstruction explains the
alarm (``T1 <= T1_limit``), the channel is visible enough
(``u_k^T S^-1 u_k >= min_visibility``); the correction is clipped to
``max_correction`` fault-free stds of the channel. Otherwise ``zhat = z``.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import combinations

import numpy as np
from scipy import stats

from models.channels import SAMPLE_PERIOD

#: The paper's number of kept principal components and significance level.
DP_DEFAULT = 3
ALPHA_DEFAULT = 0.1
#: Largest number of lags of dynamic PCA the fdi_pca block carries parameters for.
LAGS_MAX = 2
#: Default safe-accommodation settings (see the module docstring).
CONFIRM_DEFAULT = 3
MAX_CORRECTION_DEFAULT = 2.0
MIN_VISIBILITY_DEFAULT = 1.0

#: Loadings of the synthetic 3-factor distribution behind :func:`placeholder_model`.
PLACEHOLDER_LOADINGS = np.array([
    [1.0, 0.0, 0.0],
    [0.6, 0.8, 0.0],
    [0.0, 1.0, 0.2],
    [0.0, 0.6, 0.8],
    [0.3, 0.0, 1.0],
    [0.8, -0.4, 0.5],
])
#: Variances of the independent part of each channel of that distribution
#: (distinct, so that every eigenvalue is simple and the loadings unique).
PLACEHOLDER_NOISE = np.array([0.01, 0.02, 0.03, 0.05, 0.07, 0.1])


def chi2_limit(dof: int, alpha: float) -> float:
    """Upper ``alpha`` point of the chi-square distribution with ``dof`` degrees of freedom."""
    _check_alpha(alpha)
    return float(stats.chi2.ppf(1.0 - alpha, dof))


def jackson_mudholkar_limit(residual_eigenvalues, alpha: float) -> float:
    """Jackson-Mudholkar (1979) upper control limit of ``Q`` at level ``alpha``.

    With ``theta_i = sum_j lambda_j^i`` over the residual eigenvalues and
    ``h0 = 1 - 2 theta_1 theta_3 / (3 theta_2^2)``::

        Q_alpha = theta_1 [c_alpha sqrt(2 theta_2 h0^2) / theta_1 + 1
                           + theta_2 h0 (h0 - 1) / theta_1^2] ^ (1 / h0)

    ``c_alpha`` the standard normal ``(1 - alpha)`` quantile. When ``h0 <= 0``
    (very unequal eigenvalues) the approximation breaks down and Box's
    ``g chi2(h)`` with ``g = theta_2 / theta_1``, ``h = theta_1^2 / theta_2``
    is used instead.
    """
    _check_alpha(alpha)
    lam = np.asarray(residual_eigenvalues, dtype=float)
    t1, t2, t3 = (float(np.sum(lam**i)) for i in (1, 2, 3))
    h0 = 1.0 - 2.0 * t1 * t3 / (3.0 * t2**2)
    if h0 <= 0:
        g, h = t2 / t1, t1**2 / t2
        return float(g * stats.chi2.ppf(1.0 - alpha, h))
    c = float(stats.norm.ppf(1.0 - alpha))
    base = c * np.sqrt(2.0 * t2 * h0**2) / t1 + 1.0 + t2 * h0 * (h0 - 1.0) / t1**2
    return float(t1 * base ** (1.0 / h0))


def _check_alpha(alpha, name="alpha"):
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"{name}={alpha} must lie strictly between 0 and 1 (e.g. 0.1 or 0.01)")


def residual_limits(r: int, alpha: float) -> tuple[float, float]:
    """``(T1_limit, T2_limit)`` at level ``alpha`` for ``r`` parity dimensions (chi-square).

    ``T1`` has ``r - 1`` degrees of freedom (0 when ``r = 1``: then any single
    channel explains an alarm); pairs need ``r >= 3``, else ``T2_limit = -1``.
    """
    t1 = chi2_limit(r - 1, alpha) if r >= 2 else 0.0
    t2 = chi2_limit(r - 2, alpha) if r >= 3 else -1.0
    return t1, t2


@dataclass(frozen=True)
class PCAModel:
    """A fitted PCA parity-space model (see the module docstring).

    Attributes
    ----------
    mean, scale : ndarray, shape (m,)
        Channel normalisation.
    eigenvalues : ndarray, shape (m (lags + 1),)
        Of the covariance of the (stacked) normalised samples, descending.
    loadings : ndarray, shape (m (lags + 1), m (lags + 1))
        Eigenvectors as columns, same order.
    dp : int
        Number of kept principal components.
    alpha : float
        Significance level of the chi-square limits.
    S : ndarray, shape (r, r)
        Nominal covariance of the parity vector ``p``.
    T_limit, Q_limit, T1_limit, T2_limit : float
        Limits of ``T``, ``Q`` and the residuals after one / two reconstructions.
    n_samples : int
        Number of (stacked) samples fitted (0 for a model from a known distribution).
    lags : int
        Dynamic PCA lags (0: the paper's static PCA).
    threshold : str
        How the limits were set: ``"chi2"`` (level ``alpha``) or ``"empirical"``.
    far : float
        Target false-alarm rate of an empirical threshold (NaN for chi2).
    """

    mean: np.ndarray
    scale: np.ndarray
    eigenvalues: np.ndarray
    loadings: np.ndarray
    dp: int
    alpha: float
    S: np.ndarray
    T_limit: float
    Q_limit: float
    n_samples: int = 0
    lags: int = 0
    T1_limit: float = float("nan")
    T2_limit: float = float("nan")
    threshold: str = "chi2"
    far: float = float("nan")

    @property
    def m(self) -> int:
        """Number of channels."""
        return len(self.mean)

    @property
    def n_aug(self) -> int:
        """Entries of a stacked sample, ``m (lags + 1)``."""
        return self.m * (self.lags + 1)

    @property
    def r(self) -> int:
        """Parity dimensions (degrees of freedom of ``T``)."""
        return self.n_aug - self.dp

    @property
    def P(self) -> np.ndarray:
        """Kept loadings (n_aug x dp)."""
        return self.loadings[:, :self.dp]

    @property
    def V(self) -> np.ndarray:
        """Residual loadings, the parity matrix (n_aug x r)."""
        return self.loadings[:, self.dp:]

    @property
    def Sinv(self) -> np.ndarray:
        """Inverse of :attr:`S`, symmetrised."""
        inv = np.linalg.inv(self.S)
        return 0.5 * (inv + inv.T)

    @property
    def U(self) -> np.ndarray:
        """Fault directions in parity space (m x r): row k is ``u_k = V^T xi_k``."""
        return self.V.reshape(self.lags + 1, self.m, self.r).sum(axis=0)

    @property
    def explained(self) -> float:
        """Share of the (normalised) variance carried by the kept components."""
        return float(self.eigenvalues[:self.dp].sum() / self.eigenvalues.sum())

    def to_parameters(self) -> dict:
        """The fitted model as ``fdi_pca`` parameter values (bare names -> float).

        ``V`` and ``Sinv`` are written padded with zeros to the block's fixed
        size (``m (LAGS_MAX + 1)`` rows, one column fewer), so one FMU serves
        every fitted model: any ``dp``, any ``lags <= LAGS_MAX``.
        """
        n, c = padded_size(self.m)
        V = np.zeros((n, c))
        V[:self.n_aug, :self.r] = self.V
        Sinv = np.zeros((c, c))
        Sinv[:self.r, :self.r] = self.Sinv
        out = {}
        for i in range(self.m):
            out[f"mean[{i + 1}]"] = float(self.mean[i])
        for i in range(self.m):
            out[f"scale[{i + 1}]"] = float(self.scale[i])
        for name, mat in (("V", V), ("Sinv", Sinv)):
            for i in range(mat.shape[0]):
                for j in range(mat.shape[1]):
                    out[f"{name}[{i + 1},{j + 1}]"] = float(mat[i, j])
        out.update(T_threshold=float(self.T_limit), Q_threshold=float(self.Q_limit),
                   T1_threshold=float(self.T1_limit), T2_threshold=float(self.T2_limit))
        out["lags"] = int(self.lags)
        return out


def padded_size(m: int) -> tuple[int, int]:
    """Rows and columns of the block's ``V`` parameters for ``m`` channels."""
    n = m * (LAGS_MAX + 1)
    return n, n - 1


def _sorted_eigen(R):
    lam, vec = np.linalg.eigh(0.5 * (R + R.T))
    order = np.argsort(lam)[::-1]
    lam, vec = lam[order], vec[:, order]
    signs = np.sign(vec[np.abs(vec).argmax(axis=0), np.arange(vec.shape[1])])
    return lam, vec * signs


def _check_lags(lags):
    if int(lags) != lags or not 0 <= lags <= LAGS_MAX:
        raise ValueError(f"lags={lags} must be an integer 0..{LAGS_MAX} (0: the paper's static PCA)")


def from_correlation(mean, scale, R, dp: int = DP_DEFAULT, alpha: float = ALPHA_DEFAULT,
                     n_samples: int = 0, lags: int = 0) -> PCAModel:
    """Build the model from a channel normalisation and the covariance of the normalised samples.

    Parameters
    ----------
    mean, scale : array_like, shape (m,)
    R : array_like, shape (m (lags + 1), m (lags + 1))
        Covariance of the (stacked) normalised samples; for ``lags = 0`` the
        correlation matrix of the channels.
    dp : int
        Kept components, ``1 <= dp < m (lags + 1)``.
    alpha : float
        Significance level of the limits.
    n_samples : int, optional
        Recorded in the model for reports.
    lags : int
        Dynamic PCA lags.

    Raises
    ------
    ValueError
        ``dp`` or ``lags`` out of range, or a residual eigenvalue that is zero
        (an exact linear relation between channels makes ``S`` singular).
    """
    _check_lags(lags)
    mean, scale, R = (np.asarray(a, dtype=float) for a in (mean, scale, R))
    n = len(mean) * (lags + 1)
    if R.shape != (n, n):
        raise ValueError(f"R has shape {R.shape}, expected ({n}, {n}) for {len(mean)} channels and lags={lags}")
    if not 1 <= dp < n:
        raise ValueError(f"dp={dp} must be between 1 and {n - 1} (m={n} "
                         f"{'channels' if lags == 0 else 'stacked entries'})")
    _check_alpha(alpha)
    lam, vec = _sorted_eigen(R)
    if lam[-1] <= 1e-12 * lam[0]:
        raise ValueError(
            f"the smallest eigenvalue of the correlation matrix is {lam[-1]:.3g}: the channels "
            "are linearly dependent, so the parity covariance is singular; add measurement "
            "noise to the fitting runs")
    V = vec[:, dp:]
    S = V.T @ R @ V
    S = 0.5 * (S + S.T)
    t1, t2 = residual_limits(n - dp, alpha)
    return PCAModel(mean=mean, scale=scale, eigenvalues=lam, loadings=vec, dp=dp, alpha=alpha, S=S,
                    T_limit=chi2_limit(n - dp, alpha), Q_limit=jackson_mudholkar_limit(lam[dp:], alpha),
                    n_samples=n_samples, lags=int(lags), T1_limit=t1, T2_limit=t2)


def _runs(Z) -> list[np.ndarray]:
    runs = [np.asarray(z, dtype=float) for z in Z] if isinstance(Z, (list, tuple)) else [np.asarray(Z, float)]
    for z in runs:
        if z.ndim != 2:
            raise ValueError(f"need (n x m) sample matrices, got shape {z.shape}")
    if len({z.shape[1] for z in runs}) != 1:
        raise ValueError("the runs have different numbers of channels")
    return runs


def stack(Zn, lags: int) -> np.ndarray:
    """Rows ``[zn(k), zn(k-1), ..., zn(k-lags)]`` for ``k = lags .. n-1`` of one run (n - lags rows)."""
    Zn = np.asarray(Zn, dtype=float)
    n = Zn.shape[0]
    if n <= lags:
        return np.zeros((0, Zn.shape[1] * (lags + 1)))
    return np.hstack([Zn[lags - l:n - l] for l in range(lags + 1)])


def fit(Z, dp: int = DP_DEFAULT, alpha: float = ALPHA_DEFAULT, lags: int = 0) -> PCAModel:
    """Fit the model to fault-free samples.

    Parameters
    ----------
    Z : array_like (n, m), or a list of them
        One row per sample instant, one column per channel; a list holds
        separate runs (lagged samples are stacked within each run only).
    dp, alpha :
        See :func:`from_correlation`.
    lags : int
        Dynamic PCA lags (0: the paper).

    Raises
    ------
    ValueError
        Fewer stacked samples than entries + 1, non-finite values, or a
        constant channel.
    """
    _check_lags(lags)
    runs = _runs(Z)
    allz = np.vstack(runs)
    m = allz.shape[1]
    n_rows = sum(max(0, len(z) - lags) for z in runs)
    if n_rows <= m * (lags + 1):
        raise ValueError(f"need an (n x m) sample matrix with n > m{'' if lags == 0 else ' (lags + 1)'}, "
                         f"got shape {allz.shape}" + (f" ({n_rows} stacked rows)" if lags else ""))
    if not np.all(np.isfinite(allz)):
        raise ValueError("the fitting samples contain NaN or infinite values")
    mean = allz.mean(axis=0)
    scale = allz.std(axis=0, ddof=1)
    flat = np.flatnonzero(scale <= 1e-12 * np.maximum(1.0, np.abs(mean)))
    if flat.size:
        raise ValueError(f"channel {flat[0] + 1} is constant in the fitting data "
                         f"(std {scale[flat[0]]:.3g}); it cannot be normalised")
    if lags == 0:
        R = np.corrcoef(allz, rowvar=False)
    else:
        X = np.vstack([stack((z - mean) / scale, lags) for z in runs])
        R = np.cov(X, rowvar=False)
    return from_correlation(mean, scale, R, dp, alpha, n_samples=n_rows, lags=lags)


def placeholder_correlation() -> np.ndarray:
    """Correlation matrix of the synthetic distribution behind :func:`placeholder_model`.

    ``z = L f + e`` with ``f ~ N(0, I_3)``, ``e ~ N(0, diag(PLACEHOLDER_NOISE))`` and
    ``L = PLACEHOLDER_LOADINGS``, normalised to unit variances. It is not a model
    of the arm: it only makes the block well defined before ``fit-fdi`` ran.
    """
    C = PLACEHOLDER_LOADINGS @ PLACEHOLDER_LOADINGS.T + np.diag(PLACEHOLDER_NOISE)
    d = np.sqrt(np.diag(C))
    return C / np.outer(d, d)


def placeholder_model(dp: int = DP_DEFAULT, alpha: float = ALPHA_DEFAULT) -> PCAModel:
    """The model of the synthetic distribution (zero means, unit scales); see
    :func:`placeholder_correlation`."""
    return from_correlation(np.zeros(6), np.ones(6), placeholder_correlation(), dp, alpha)


def pairs(m: int) -> tuple:
    """The channel pairs ``(i, j)``, ``i < j`` (0-based), in the order DF_ij are tried."""
    return tuple(combinations(range(m), 2))


def statistics(model: PCAModel, X) -> dict:
    """The memoryless statistics of stacked normalised samples ``X`` (n x n_aug).

    Returns
    -------
    dict of ndarray
        ``T``, ``Q``, ``T1``, ``T2`` (n,); ``DF``, ``f`` (n, m) (``f`` the
        reconstruction in normalised units); ``pair`` (n,) index into
        :func:`pairs` of the best pair; ``den`` (m,) ``u_k^T S^-1 u_k``.
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    p = X @ model.V
    Sinv, U = model.Sinv, model.U
    w = p @ Sinv
    T = np.einsum("ij,ij->i", p, w)
    Q = np.einsum("ij,ij->i", p, p)
    num = w @ U.T                                        # u_k^T S^-1 p, (n, m)
    G = U @ Sinv @ U.T                                   # u_i^T S^-1 u_j
    den = np.maximum(np.diag(G), 1e-300)
    DF = num**2 / den
    pair_df = np.column_stack([_pair_df(num[:, i], num[:, j], G[i, i], G[j, j], G[i, j])
                               for i, j in pairs(model.m)] or [np.zeros(len(X))])
    best_pair = pair_df.argmax(axis=1)
    T2 = T - pair_df.max(axis=1)
    return {"T": T, "Q": Q, "DF": DF, "T1": T - DF.max(axis=1), "T2": T2, "pair": best_pair,
            "f": num / den, "den": den}


def _pair_df(ni, nj, gii, gjj, gij):
    """Contribution of the pair (i, j): ``a^T G^-1 a`` with ``a = (ni, nj)``; the larger single one
    when the two directions are (nearly) collinear."""
    det = gii * gjj - gij**2
    single = np.maximum(ni**2 / max(gii, 1e-300), nj**2 / max(gjj, 1e-300))
    if det <= 1e-9 * max(gii * gjj, 1e-300):
        return single
    return (gjj * ni**2 - 2 * gij * ni * nj + gii * nj**2) / det


def calibrate(model: PCAModel, runs, far: float, skip_rows: int = 0) -> PCAModel:
    """The model with empirical limits: the ``1 - far`` quantiles of ``T``, ``Q``, ``T1``, ``T2``
    on held-out fault-free runs (each n x m, their first ``skip_rows`` samples left out).

    Raises
    ------
    ValueError
        ``far`` outside (0, 1), or fewer than ``1 / far`` held-out samples (the
        quantile would be the largest sample, not an estimate).
    """
    _check_alpha(far, "far")
    rows = []
    for z in _runs(runs):
        X = stack((z - model.mean) / model.scale, model.lags)
        rows.append(X[max(0, skip_rows - model.lags):])
    X = np.vstack(rows)
    if len(X) * far < 1:
        raise ValueError(f"{len(X)} held-out samples are too few to place a threshold at a false-alarm "
                         f"rate of {far:g} (need at least {int(np.ceil(1 / far))}); record more held-out laps")
    s = statistics(model, X)
    q = lambda v: float(np.quantile(v, 1 - far))  # noqa: E731
    return replace(model, T_limit=q(s["T"]), Q_limit=q(s["Q"]), T1_limit=q(s["T1"]),
                   T2_limit=q(s["T2"]) if model.T2_limit >= 0 else model.T2_limit,
                   threshold="empirical", far=float(far))


def monitor(model: PCAModel, Z, *, ts: float = SAMPLE_PERIOD, holdoff: float = 0.0, accommodate: bool = True,
            confirm: int = CONFIRM_DEFAULT, max_correction: float = MAX_CORRECTION_DEFAULT,
            min_visibility: float = MIN_VISIBILITY_DEFAULT) -> dict:
    """Run the online detector over one run's samples (numpy twin of the ``fdi_pca`` block).

    Parameters
    ----------
    model : PCAModel
    Z : array_like, shape (n, m) or (m,)
        Consecutive samples of one run (sample k at ``t = k ts``).
    ts, holdoff, accommodate, confirm, max_correction, min_visibility :
        The block's parameters of the same names (see the module docstring).

    Returns
    -------
    dict of ndarray
        ``T``, ``Q``, ``T1``, ``T2`` (n,), ``DF`` (n, m), ``alarm`` (bool),
        ``sensor`` (int, 0 = none, 1-based), ``faulty`` (n, m) bool,
        ``accommodated`` (bool), ``zhat`` (n, m), ``f`` (n, m) the fault size
        estimates per channel in channel units.
    """
    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    n, m = Z.shape
    Zn = (Z - model.mean) / model.scale
    L = model.lags
    padded = np.vstack([np.repeat(Zn[:1], L, axis=0), Zn]) if L else Zn   # history before k = 0: z(0)
    s = statistics(model, stack(padded, L))
    t = np.arange(n) * ts
    alarm = (s["T"] > model.T_limit) & (t >= holdoff - 1e-9) & (np.arange(n) >= L)
    best = s["DF"].argmax(axis=1)
    sensor = np.where(alarm, best + 1, 0)
    pair_ok = alarm & (s["T1"] > model.T1_limit) & (s["T2"] <= model.T2_limit)
    faulty = np.zeros((n, m), bool)
    faulty[np.flatnonzero(alarm), best[alarm]] = True
    pi = np.array(pairs(m))[s["pair"]]
    rows = np.flatnonzero(pair_ok)
    faulty[rows] = False
    faulty[rows, pi[rows, 0]] = True
    faulty[rows, pi[rows, 1]] = True
    count = np.zeros(n, int)
    for k in range(n):
        count[k] = 0 if not alarm[k] else (count[k - 1] + 1 if k and sensor[k - 1] == sensor[k] else 1)
    f = s["f"] * model.scale
    acc = (bool(accommodate) & alarm & (count >= confirm) & (s["T1"] <= model.T1_limit)
           & (s["den"][best] >= min_visibility))
    zhat = Z.copy()
    bound = max_correction * model.scale[best]
    rows = np.flatnonzero(acc)
    zhat[rows, best[rows]] -= np.clip(f[rows, best[rows]], -bound[rows], bound[rows])
    return {"T": s["T"], "Q": s["Q"], "T1": s["T1"], "T2": s["T2"], "DF": s["DF"], "alarm": alarm,
            "sensor": sensor, "faulty": faulty, "accommodated": acc, "zhat": zhat, "f": f}
