"""Offline fitting of the paper's PCA parity-space detector (numpy/scipy).

From fault-free samples ``Z`` (n x m):

1. normalise each channel by its mean and standard deviation,
   ``zn = (z - mean) / scale``;
2. eigen-decompose the correlation matrix ``R = cov(zn)``, eigenvalues in
   descending order, each eigenvector's largest entry made positive (so a
   fit is reproducible to the sign);
3. keep ``dp`` principal components ``P`` (m x dp); the others are the
   residual loadings ``V`` (m x (m - dp)) with ``V^T V = I`` and
   ``P^T V = 0``;
4. ``p = V^T zn`` has nominal covariance ``S = V^T R V`` (the residual
   eigenvalues on the diagonal when fitted from the same data);
5. limits at level ``alpha``: ``T = p^T S^-1 p`` against the chi-square
   ``(1 - alpha)`` quantile with ``m - dp`` degrees of freedom, and the squared
   prediction error ``Q = zn^T (I - P P^T) zn`` against the Jackson-Mudholkar
   limit from the residual eigenvalues.

Online (:func:`monitor`, the numpy twin of the ``fdi_pca`` block): alarm when
``T > T_limit``; isolation by ``DF_k = (v_k^T S^-1 p)^2 / (v_k^T S^-1 v_k)``,
``v_k`` the k-th row of V. ``DF_k`` is the generalised likelihood ratio of a
fault of unknown size along channel k, and equally the reconstruction-based
contribution of channel k to ``T`` (Alcala & Qin): the fault size estimate
``f_k = v_k^T S^-1 p / v_k^T S^-1 v_k`` (normalised units) is the shift of
``zn_k`` that minimises ``T``, and ``T`` drops by exactly ``DF_k`` when it is
removed. Accommodation uses that reconstruction: ``zhat`` equals ``z`` with
the isolated channel ``k`` replaced by ``z_k - scale_k f_k``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

#: The paper's number of kept principal components and significance level.
DP_DEFAULT = 3
ALPHA_DEFAULT = 0.1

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


def _check_alpha(alpha):
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha={alpha} must lie strictly between 0 and 1 (e.g. 0.1 or 0.01)")


@dataclass(frozen=True)
class PCAModel:
    """A fitted PCA parity-space model (see the module docstring).

    Attributes
    ----------
    mean, scale : ndarray, shape (m,)
        Channel normalisation.
    eigenvalues : ndarray, shape (m,)
        Of the correlation matrix, descending.
    loadings : ndarray, shape (m, m)
        Eigenvectors as columns, same order.
    dp : int
        Number of kept principal components.
    alpha : float
        Significance level of both limits.
    S : ndarray, shape (m - dp, m - dp)
        Nominal covariance of the parity vector ``p``.
    T_limit, Q_limit : float
    n_samples : int
        Number of samples fitted (0 for a model from a known distribution).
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

    @property
    def m(self) -> int:
        """Number of channels."""
        return len(self.mean)

    @property
    def P(self) -> np.ndarray:
        """Kept loadings (m x dp)."""
        return self.loadings[:, :self.dp]

    @property
    def V(self) -> np.ndarray:
        """Residual loadings, the parity matrix (m x (m - dp))."""
        return self.loadings[:, self.dp:]

    @property
    def Sinv(self) -> np.ndarray:
        """Inverse of :attr:`S`, symmetrised."""
        inv = np.linalg.inv(self.S)
        return 0.5 * (inv + inv.T)

    @property
    def explained(self) -> float:
        """Share of the (normalised) variance carried by the kept components."""
        return float(self.eigenvalues[:self.dp].sum() / self.eigenvalues.sum())

    def to_parameters(self) -> dict:
        """The fitted model as ``fdi_pca`` parameter values (bare names -> float)."""
        out = {}
        for i in range(self.m):
            out[f"mean[{i + 1}]"] = float(self.mean[i])
        for i in range(self.m):
            out[f"scale[{i + 1}]"] = float(self.scale[i])
        for name, mat in (("P", self.P), ("V", self.V), ("Sinv", self.Sinv)):
            for i in range(mat.shape[0]):
                for j in range(mat.shape[1]):
                    out[f"{name}[{i + 1},{j + 1}]"] = float(mat[i, j])
        out["T_threshold"] = float(self.T_limit)
        out["Q_threshold"] = float(self.Q_limit)
        return out


def _sorted_eigen(R):
    lam, vec = np.linalg.eigh(0.5 * (R + R.T))
    order = np.argsort(lam)[::-1]
    lam, vec = lam[order], vec[:, order]
    signs = np.sign(vec[np.abs(vec).argmax(axis=0), np.arange(vec.shape[1])])
    return lam, vec * signs


def from_correlation(mean, scale, R, dp: int = DP_DEFAULT, alpha: float = ALPHA_DEFAULT,
                     n_samples: int = 0) -> PCAModel:
    """Build the model from a channel normalisation and a correlation matrix.

    Parameters
    ----------
    mean, scale : array_like, shape (m,)
    R : array_like, shape (m, m)
        Correlation matrix of the normalised channels.
    dp : int
        Kept components, ``1 <= dp < m``.
    alpha : float
        Significance level of the limits.
    n_samples : int, optional
        Recorded in the model for reports.

    Raises
    ------
    ValueError
        ``dp`` out of range, or a residual eigenvalue that is zero (an exact
        linear relation between channels makes ``S`` singular).
    """
    mean, scale, R = (np.asarray(a, dtype=float) for a in (mean, scale, R))
    m = len(mean)
    if not 1 <= dp < m:
        raise ValueError(f"dp={dp} must be between 1 and {m - 1} (m={m} channels)")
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
    return PCAModel(mean=mean, scale=scale, eigenvalues=lam, loadings=vec, dp=dp, alpha=alpha, S=S,
                    T_limit=chi2_limit(m - dp, alpha),
                    Q_limit=jackson_mudholkar_limit(lam[dp:], alpha), n_samples=n_samples)


def fit(Z, dp: int = DP_DEFAULT, alpha: float = ALPHA_DEFAULT) -> PCAModel:
    """Fit the model to fault-free samples.

    Parameters
    ----------
    Z : array_like, shape (n, m)
        One row per sample instant, one column per channel.
    dp, alpha :
        See :func:`from_correlation`.

    Raises
    ------
    ValueError
        Fewer samples than channels + 1, non-finite values, or a constant channel.
    """
    Z = np.asarray(Z, dtype=float)
    if Z.ndim != 2 or Z.shape[0] <= Z.shape[1]:
        raise ValueError(f"need an (n x m) sample matrix with n > m, got shape {Z.shape}")
    if not np.all(np.isfinite(Z)):
        raise ValueError("the fitting samples contain NaN or infinite values")
    mean = Z.mean(axis=0)
    scale = Z.std(axis=0, ddof=1)
    flat = np.flatnonzero(scale <= 1e-12 * np.maximum(1.0, np.abs(mean)))
    if flat.size:
        raise ValueError(f"channel {flat[0] + 1} is constant in the fitting data "
                         f"(std {scale[flat[0]]:.3g}); it cannot be normalised")
    R = np.corrcoef(Z, rowvar=False)
    return from_correlation(mean, scale, R, dp, alpha, n_samples=Z.shape[0])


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


def monitor(model: PCAModel, Z, min_visibility: float = 1.0) -> dict:
    """Run the online detector on samples (numpy twin of the ``fdi_pca`` block).

    Parameters
    ----------
    model : PCAModel
    Z : array_like, shape (n, m) or (m,)
    min_visibility : float
        Accommodate an isolated channel only if ``v_k^T Sinv v_k`` reaches it
        (the block's parameter of the same name).

    Returns
    -------
    dict of ndarray
        ``T``, ``Q`` (n,), ``DF`` (n, m), ``alarm`` (bool), ``sensor`` (int,
        0 = none, 1-based), ``zhat`` (n, m), ``f`` (n, m) the fault size
        estimates per channel in channel units.
    """
    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    zn = (Z - model.mean) / model.scale
    p = zn @ model.V
    Sinv = model.Sinv
    w = p @ Sinv
    T = np.einsum("ij,ij->i", p, w)
    r = zn - (zn @ model.P) @ model.P.T
    Q = np.einsum("ij,ij->i", r, r)
    num = w @ model.V.T                                   # v_k^T S^-1 p, (n, m)
    den = np.maximum(np.einsum("kj,jl,kl->k", model.V, Sinv, model.V), 1e-300)
    DF = num**2 / den
    alarm = T > model.T_limit
    sensor = np.where(alarm, DF.argmax(axis=1) + 1, 0)
    f = num / den * model.scale
    zhat = Z.copy()
    rows = np.flatnonzero(alarm & (den[np.maximum(sensor, 1) - 1] >= min_visibility))
    zhat[rows, sensor[rows] - 1] -= f[rows, sensor[rows] - 1]
    return {"T": T, "Q": Q, "DF": DF, "alarm": alarm, "sensor": sensor, "zhat": zhat, "f": f}
