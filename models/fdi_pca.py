"""The fdi_pca block: the paper's PCA parity-space detector, online part.

A memoryless function of the measurement ``z[1..6]`` and the fitted model
(SYSTEM.md, *fdi_pca*; the maths is in :mod:`models.pca`, whose
:func:`models.pca.monitor` is this block's numpy twin)::

    zn = (z - mean) / scale            p = V^T zn          w = Sinv p
    T  = p^T w                         Q = |zn - P P^T zn|^2
    DF_k = (v_k^T w)^2 / (v_k^T Sinv v_k)      (v_k: row k of V)
    alarm  = T > T_threshold
    sensor = argmax_k DF_k if alarm else 0     (ties: lowest k)
    zhat   = z, with z_sensor - scale_sensor * (v^T w) / (v^T Sinv v) if alarm
             and v^T Sinv v >= min_visibility

``DF_k`` is the reconstruction-based contribution of channel k to ``T``, so
``zhat`` is the reconstruction that lowers ``T`` by ``DF_sensor``. ``Q`` and
its Jackson-Mudholkar limit are reported but do not raise the alarm (the
paper's test is the chi-square one on ``T``).

Accommodation is withheld for a channel the parity space barely sees: the
reconstruction's standard deviation is ``1 / sqrt(v_k^T Sinv v_k)`` channel
stds, so below ``min_visibility`` (default 1: the reconstruction would be less
precise than the channel's own spread) ``zhat`` keeps ``z``. On the arm's lap
that is q1 (``v^T Sinv v`` about 0.07 against 12-250 for the others), whose
reconstruction otherwise moved q1 by hundreds of radians and made a controller
fed by ``zhat`` diverge.

The fitted model enters as parameters ``mean[i]``, ``scale[i]``, ``P[i,j]``
(m x dp), ``V[i,j]`` (m x (m - dp)), ``Sinv[i,j]``, ``T_threshold`` and
``Q_threshold`` (echoed by the outputs ``T_limit``, ``Q_limit``, whose names
SYSTEM.md fixes; a block may not use one name twice), so
one FMU serves every fitted model with the same ``dp``; ``armcosim fit-fdi``
writes them to ``build/params/fdi_pca.ssv``. The defaults are a placeholder
(:func:`models.pca.placeholder_model`, a synthetic distribution, not the
arm); the block's description says so.
"""
from __future__ import annotations

import casadi as ca

from models import pca
from models.block import Block, Named, Variable, make_functions, symbols, vector_variables
from models.sensors import CHANNELS, UNITS

_M = len(CHANNELS)


def _parameters(model: pca.PCAModel):
    values = model.to_parameters()
    pars = []
    for i in range(1, _M + 1):
        pars.append(Variable(f"mean[{i}]", f"fault-free mean of channel {i} ({CHANNELS[i - 1]})",
                             UNITS[i - 1], values[f"mean[{i}]"]))
    for i in range(1, _M + 1):
        pars.append(Variable(f"scale[{i}]", f"fault-free standard deviation of channel {i}",
                             UNITS[i - 1], values[f"scale[{i}]"]))
    for name, what, cols in (("P", "kept principal loading", model.dp),
                             ("V", "parity matrix (residual loading)", _M - model.dp),
                             ("Sinv", "inverse nominal covariance of p", _M - model.dp)):
        rows = _M if name != "Sinv" else _M - model.dp
        for i in range(1, rows + 1):
            for j in range(1, cols + 1):
                pars.append(Variable(f"{name}[{i},{j}]", f"{what}, entry ({i},{j})", "1",
                                     values[f"{name}[{i},{j}]"]))
    pars.append(Variable("T_threshold", f"alarm threshold of T: chi-square({_M - model.dp}) "
                                        "quantile at level alpha (output T_limit)", "1",
                         values["T_threshold"]))
    pars.append(Variable("Q_threshold", "Jackson-Mudholkar limit of Q at level alpha "
                                        "(output Q_limit)", "1", values["Q_threshold"]))
    pars.append(Variable("min_visibility", "accommodate the isolated channel only if v_k^T Sinv v_k "
                                           "is at least this (else zhat keeps z)", "1", 1.0,
                         tunable=True))
    return pars


def _matrix(P, name, rows, cols):
    return ca.vertcat(*[ca.horzcat(*[P[f"{name}[{i},{j}]"] for j in range(1, cols + 1)])
                        for i in range(1, rows + 1)])


def detector_expressions(z, P, dp: int):
    """The online detector as CasADi expressions of ``z`` and named parameters ``P``.

    Returns
    -------
    dict of casadi.SX
        ``alarm, sensor, T, T_limit, Q, Q_limit, DF (m), zhat (m)``.
    """
    r = _M - dp
    mean, scale = P.vector("mean", _M), P.vector("scale", _M)
    Pk, V, Sinv = _matrix(P, "P", _M, dp), _matrix(P, "V", _M, r), _matrix(P, "Sinv", r, r)
    zn = (z - mean) / scale
    p = V.T @ zn
    w = Sinv @ p
    T = ca.dot(p, w)
    res = zn - Pk @ (Pk.T @ zn)
    Q = ca.dot(res, res)
    num = V @ w                                            # v_k^T Sinv p
    den = ca.fmax(ca.sum2((V @ Sinv) * V), 1e-300)         # v_k^T Sinv v_k
    DF = num**2 / den
    alarm = T > P["T_threshold"]
    best, best_df = ca.SX(1), DF[0]
    for k in range(1, _M):
        better = DF[k] > best_df
        best = ca.if_else(better, k + 1, best)
        best_df = ca.if_else(better, DF[k], best_df)
    sensor = ca.if_else(alarm, best, 0)
    shift = ca.if_else(den >= P["min_visibility"], num / den * scale, 0)
    zhat = ca.vertcat(*[z[k] - ca.if_else(sensor == k + 1, shift[k], 0) for k in range(_M)])
    return {"alarm": alarm, "sensor": sensor, "T": T, "T_limit": P["T_threshold"], "Q": Q,
            "Q_limit": P["Q_threshold"], "DF": DF, "zhat": zhat}


def fdi_pca_block(model: pca.PCAModel | None = None) -> Block:
    """The PCA parity-space detector with GLR isolation and reconstruction.

    Parameters
    ----------
    model : models.pca.PCAModel, optional
        Fitted model giving the parameter defaults (and ``dp``); default the
        placeholder :func:`models.pca.placeholder_model` with ``dp = 3``.

    Returns
    -------
    Block
        ``fdi_pca``: no states, outputs a pure function of ``z`` and parameters.
    """
    placeholder = model is None
    model = pca.placeholder_model() if placeholder else model
    parameters = _parameters(model)
    inputs = [Variable(f"z[{i}]", f"measured {CHANNELS[i - 1]}", UNITS[i - 1]) for i in range(1, _M + 1)]
    outputs = ([Variable("alarm", "T exceeds T_limit (a sensor fault is detected)", "1",
                         type="Boolean"),
                Variable("sensor", "isolated channel 1..6 (largest DF), 0 = no alarm", "1",
                         type="Integer"),
                Variable("T", "detection statistic p^T S^-1 p of the parity vector", "1"),
                Variable("T_limit", "alarm threshold of T", "1"),
                Variable("Q", "squared prediction error of the normalised measurement", "1"),
                Variable("Q_limit", "Jackson-Mudholkar limit of Q", "1")]
               + vector_variables("DF", _M, "isolation decision function of channel {i}", "1")
               + [Variable(f"zhat[{i}]", f"accommodated {CHANNELS[i - 1]}: z, with the isolated "
                           "channel replaced by its PCA reconstruction", UNITS[i - 1])
                  for i in range(1, _M + 1)])
    t, x, z, u, p = symbols({"u": _M, "p": len(parameters)})
    P = Named(parameters, p)
    e = detector_expressions(u, P, model.dp)
    y = ca.vertcat(e["alarm"], e["sensor"], e["T"], e["T_limit"], e["Q"], e["Q_limit"],
                   e["DF"], e["zhat"])
    description = ("PCA parity-space sensor FDI (Gu, Meng, Cook 2000): chi-square test of the "
                   "whitened parity vector, GLR isolation, reconstruction of the isolated channel")
    if placeholder:
        description += ("; PLACEHOLDER model from a synthetic distribution: load "
                        "build/params/fdi_pca.ssv (armcosim fit-fdi)")
    return Block(name="fdi_pca", description=description, parameters=parameters, inputs=inputs,
                 outputs=outputs, **make_functions(t, x, z, u, p, y=y))
