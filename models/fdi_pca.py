"""The fdi_pca block: the paper's PCA parity-space detector, online part.

A sampled block (discrete state, sample period ``Ts``; see :mod:`models.block`)
of the measurement ``z[1..6]`` and the fitted model (docs/blocks.md, *fdi_pca*; the
maths is in :mod:`models.pca`, whose :func:`models.pca.monitor` is this
block's numpy twin). At each sample instant::

    zn = (z - mean) / scale         x = [zn, zn(k-1), zn(k-2)]     p = V^T x     w = Sinv p
    T  = p^T w                      Q = p^T p   (= |x - P P^T x|^2: the unwhitened statistic)
    u_k = sum over lag blocks of row k of V          DF_k = (u_k^T w)^2 / (u_k^T Sinv u_k)
    alarm  = T > T_threshold, from t >= holdoff and once lags samples of history exist
    sensor = argmax_k DF_k if alarm else 0     (ties: lowest k)
    faulty = {sensor}, or the best pair (i, j) when T - DF_sensor > T1_threshold
             and T - DF_ij <= T2_threshold (two channels explain the alarm, one does not)

With the paper's settings (``lags = 0``, chi-square thresholds from
``fit-fdi``, ``holdoff = 0``) ``alarm``, ``sensor``, ``T``, ``Q`` and ``DF``
are the paper's memoryless statistics: the discrete state only holds the two
previous samples (dynamic PCA) and the isolation history (accommodation).

Accommodation (``zhat``)
------------------------
``zhat = z`` except that channel ``sensor`` is replaced by its reconstruction
``z_k - scale_k f_k`` (``f_k = u_k^T w / u_k^T Sinv u_k``) when every one of
these holds:

- ``accommodate`` is true (a tunable Boolean; false gives ``zhat = z`` exactly);
- the same channel has been isolated at ``confirm`` consecutive samples (a
  flipping isolation falls back to raw ``z``);
- the single-channel reconstruction explains the alarm: ``T - DF_sensor <=
  T1_threshold``, i.e. the other channels agree with it (else raw ``z``);
- the parity space sees the channel: ``u_k^T Sinv u_k >= min_visibility``
  (the reconstruction's std is ``1 / sqrt(u_k^T Sinv u_k)`` channel stds; on the
  arm's lap q1 has 0.07 against 12-250 for the others, and its reconstruction
  once moved q1 by hundreds of radians).

The correction is clipped to ``max_correction`` fault-free stds (``scale``)
of the channel, so a wrong reconstruction moves ``zhat`` by a bounded amount.

Parameters
----------
The fitted model enters as parameters ``mean[i]``, ``scale[i]``, ``V[i,j]``
(18 x 17: ``m (LAGS_MAX + 1)`` rows, zero-padded), ``Sinv[i,j]`` (17 x 17,
zero-padded), ``T_threshold``, ``Q_threshold`` (echoed by the outputs
``T_limit``, ``Q_limit``, whose names the interface fixes; a block may not use one
name twice), ``T1_threshold``, ``T2_threshold`` and ``lags``, so one FMU
serves every fitted model (any ``dp``, lags 0..2); ``armcosim fit-fdi``
writes them to ``build/params/fdi_pca.ssv``. The defaults are a placeholder
(:func:`models.pca.placeholder_model`, a synthetic distribution, not the
arm); the block's description says so.
"""
from __future__ import annotations

import casadi as ca

from models import pca
from models.block import Block, Check, Named, Variable, make_functions, symbols, vector_variables
from models.channels import CHANNELS, SAMPLE_PERIOD, UNITS
from models.sensors import TIME_TOLERANCE

_M = len(CHANNELS)
_N, _C = pca.padded_size(_M)            # rows of V (stacked entries), columns (parity dimensions)
_LAGS = pca.LAGS_MAX


def _parameters(model: pca.PCAModel):
    values = model.to_parameters()
    pars = []
    for i in range(1, _M + 1):
        pars.append(Variable(f"mean[{i}]", f"fault-free mean of channel {i} ({CHANNELS[i - 1]})",
                             UNITS[i - 1], values[f"mean[{i}]"]))
    for i in range(1, _M + 1):
        pars.append(Variable(f"scale[{i}]", f"fault-free standard deviation of channel {i}",
                             UNITS[i - 1], values[f"scale[{i}]"]))
    for name, what, rows in (("V", "parity matrix (residual loading), zero-padded", _N),
                             ("Sinv", "inverse nominal covariance of p, zero-padded", _C)):
        for i in range(1, rows + 1):
            for j in range(1, _C + 1):
                pars.append(Variable(f"{name}[{i},{j}]", f"{what}, entry ({i},{j})", "1",
                                     values[f"{name}[{i},{j}]"]))
    pars += [
        Variable("T_threshold", "alarm threshold of T: chi-square(r) quantile at level alpha, or a "
                                "fitted false-alarm quantile (output T_limit)", "1", values["T_threshold"]),
        Variable("Q_threshold", "limit of Q: Jackson-Mudholkar at level alpha, or fitted "
                                "(output Q_limit)", "1", values["Q_threshold"]),
        Variable("T1_threshold", "limit of T - max_k DF_k (what one channel's reconstruction leaves): "
                                 "above it one channel does not explain the alarm", "1",
                 values["T1_threshold"]),
        Variable("T2_threshold", "limit of T - max_ij DF_ij: at or below it a pair of channels explains "
                                 "the alarm (negative: pairs not identifiable)", "1", values["T2_threshold"]),
        Variable("lags", f"dynamic PCA lags of the fitted model, 0..{_LAGS} (0: the paper)", "1",
                 values["lags"], "Integer"),
        Variable("Ts", "sample period of the detector", "s", SAMPLE_PERIOD),
        Variable("holdoff", "start-up hold-off: no alarm at samples before this time", "s", 0.0,
                 tunable=True),
        Variable("accommodate", "replace the isolated channel by its reconstruction in zhat when it is "
                                "safe (false: zhat = z exactly)", "1", 1.0, "Boolean", tunable=True),
        Variable("confirm", "accommodate only after this many consecutive samples isolating the same "
                            "channel", "1", pca.CONFIRM_DEFAULT, "Integer", tunable=True),
        Variable("max_correction", "bound of the accommodation's correction, in fault-free stds "
                                   "(scale) of the channel", "1", pca.MAX_CORRECTION_DEFAULT, tunable=True),
        Variable("min_visibility", "accommodate the isolated channel only if u_k^T Sinv u_k is at least "
                                   "this (else zhat keeps z)", "1", pca.MIN_VISIBILITY_DEFAULT, tunable=True),
    ]
    return pars


def _discrete_states():
    return ([Variable("k", "samples processed so far")]
            + vector_variables("hist1", _M, "channel {i} at the previous sample")
            + vector_variables("hist2", _M, "channel {i} two samples back")
            + [Variable("count", "consecutive alarmed samples isolating the current channel"),
               Variable("alarm_s", "alarm at the last sample"), Variable("sensor_s", "isolated channel"),
               Variable("T_s", "T at the last sample"), Variable("Q_s", "Q at the last sample")]
            + vector_variables("DF_s", _M, "DF of channel {i} at the last sample")
            + vector_variables("faulty_s", _M, "channel {i} judged faulty at the last sample")
            + vector_variables("shift", _M, "accommodation's correction of channel {i} (channel unit)"))


def _matrix(P, name, rows, cols):
    return ca.vertcat(*[ca.horzcat(*[P[f"{name}[{i},{j}]"] for j in range(1, cols + 1)])
                        for i in range(1, rows + 1)])


def _argmax(values):
    """1-based index of the largest entry (ties: lowest) and the largest value."""
    best, top = ca.SX(1), values[0]
    for k in range(1, len(values)):
        better = values[k] > top
        best = ca.if_else(better, k + 1, best)
        top = ca.if_else(better, values[k], top)
    return best, top


def statistics(x, P):
    """``T, Q, DF (m), f (m), den (m), T1, T2, pair (i, j) 1-based`` of a stacked normalised sample ``x``."""
    V, Sinv = _matrix(P, "V", _N, _C), _matrix(P, "Sinv", _C, _C)
    p = V.T @ x
    w = Sinv @ p
    T, Q = ca.dot(p, w), ca.dot(p, p)
    U = sum(V[l * _M:(l + 1) * _M, :] for l in range(_LAGS + 1))      # rows u_k^T
    num = U @ w
    G = U @ Sinv @ U.T
    den = ca.fmax(ca.diag(G), 1e-300)
    DF = num**2 / den
    _, top = _argmax([DF[k] for k in range(_M)])
    pair_df = []
    for i, j in pca.pairs(_M):
        det = G[i, i] * G[j, j] - G[i, j] ** 2
        single = ca.fmax(DF[i], DF[j])
        both = (G[j, j] * num[i] ** 2 - 2 * G[i, j] * num[i] * num[j] + G[i, i] * num[j] ** 2) / \
            ca.if_else(det > 0, det, 1)
        pair_df.append(ca.if_else(det <= 1e-9 * ca.fmax(G[i, i] * G[j, j], 1e-300), single, both))
    best_pair, top_pair = _argmax(pair_df)
    pi = pj = ca.SX(0)
    for idx, (i, j) in enumerate(pca.pairs(_M)):
        pi = ca.if_else(best_pair == idx + 1, i + 1, pi)
        pj = ca.if_else(best_pair == idx + 1, j + 1, pj)
    return {"T": T, "Q": Q, "DF": DF, "f": num / den, "den": den, "T1": T - top, "T2": T - top_pair,
            "pair": (pi, pj)}


def _update(t, zs, z, P):
    """The discrete update (module docstring): next history, isolation count and held outputs."""
    k = zs[0]
    hist1, hist2 = zs[1:1 + _M], zs[1 + _M:1 + 2 * _M]
    count, sensor_prev = zs[1 + 2 * _M], zs[3 + 2 * _M]
    mean, scale = P.vector("mean", _M), P.vector("scale", _M)
    lag1 = ca.if_else(k >= 0.5, hist1, z)
    lag2 = ca.if_else(k >= 1.5, hist2, lag1)
    x = ca.vertcat(*[(v - mean) / scale for v in (z, lag1, lag2)])
    s = statistics(x, P)
    best, _ = _argmax([s["DF"][c] for c in range(_M)])
    alarm = ca.logic_and(ca.logic_and(s["T"] > P["T_threshold"], t >= P["holdoff"] - TIME_TOLERANCE),
                         k >= P["lags"] - 0.5)
    sensor = ca.if_else(alarm, best, 0)
    count_next = ca.if_else(alarm, ca.if_else(sensor == sensor_prev, count + 1, 1), 0)
    pair = ca.logic_and(ca.logic_and(alarm, s["T1"] > P["T1_threshold"]), s["T2"] <= P["T2_threshold"])
    pi, pj = s["pair"]
    faulty = [ca.logic_and(alarm, ca.if_else(pair, ca.logic_or(pi == c + 1, pj == c + 1), best == c + 1))
              for c in range(_M)]
    den_best = sum(ca.if_else(best == c + 1, s["den"][c], 0) for c in range(_M))
    safe = ca.logic_and(ca.logic_and(alarm, P["accommodate"] > 0.5),
                        ca.logic_and(count_next >= P["confirm"] - 0.5,
                                     ca.logic_and(s["T1"] <= P["T1_threshold"], den_best >= P["min_visibility"])))
    shift = []
    for c in range(_M):
        bound = P["max_correction"] * scale[c]
        corr = ca.fmin(ca.fmax(s["f"][c] * scale[c], -bound), bound)
        shift.append(ca.if_else(ca.logic_and(safe, best == c + 1), corr, 0))
    return ca.vertcat(k + 1, z, hist1, count_next, alarm, sensor, s["T"], s["Q"], s["DF"], *faulty, *shift)


def _checks(p, P):
    def check(name, violated, message, *values):
        return Check(ca.Function(f"check_{name}", [p], [ca.vertcat(violated, *values)]), message)
    return [
        check("lags", ca.logic_or(ca.logic_or(P["lags"] < 0, P["lags"] > _LAGS), ca.floor(P["lags"]) != P["lags"]),
              f"fdi_pca: lags=%g must be 0..{_LAGS} (the fitted model's dynamic PCA lags)", P["lags"]),
        check("Ts", P["Ts"] <= 0, "fdi_pca: Ts=%g s must be positive", P["Ts"]),
        check("max_correction", P["max_correction"] < 0,
              "fdi_pca: max_correction=%g must be >= 0 (fault-free stds of the channel)", P["max_correction"]),
        check("confirm", P["confirm"] < 1, "fdi_pca: confirm=%g must be at least 1 sample", P["confirm"]),
    ] + [check(f"scale_{i}", P[f"scale[{i}]"] <= 0,
               "fdi_pca: scale[%g]=%g must be positive (rerun armcosim fit-fdi)", i, P[f"scale[{i}]"])
         for i in range(1, _M + 1)]


def fdi_pca_block(model: pca.PCAModel | None = None) -> Block:
    """The PCA parity-space detector with GLR isolation and safe reconstruction.

    Parameters
    ----------
    model : models.pca.PCAModel, optional
        Fitted model giving the parameter defaults; default the placeholder
        :func:`models.pca.placeholder_model` (``dp = 3``, no lags).

    Returns
    -------
    Block
        ``fdi_pca``: a sampled block (``Ts``), outputs held between samples.
    """
    placeholder = model is None
    model = pca.placeholder_model() if placeholder else model
    parameters = _parameters(model)
    discrete = _discrete_states()
    inputs = [Variable(f"z[{i}]", f"measured {CHANNELS[i - 1]}", UNITS[i - 1]) for i in range(1, _M + 1)]
    outputs = ([Variable("alarm", "T exceeds T_limit (a sensor fault is detected)", "1", type="Boolean"),
                Variable("sensor", "isolated channel 1..6 (largest DF), 0 = no alarm", "1", type="Integer"),
                Variable("T", "detection statistic p^T S^-1 p of the parity vector", "1"),
                Variable("T_limit", "alarm threshold of T", "1"),
                Variable("Q", "squared prediction error p^T p (the unwhitened parity statistic)", "1"),
                Variable("Q_limit", "limit of Q", "1")]
               + vector_variables("DF", _M, "isolation decision function of channel {i}", "1")
               + [Variable(f"zhat[{i}]", f"accommodated {CHANNELS[i - 1]}: z, with the isolated "
                           "channel replaced by its PCA reconstruction when safe", UNITS[i - 1])
                  for i in range(1, _M + 1)]
               + vector_variables("faulty", _M, "channel {i} is judged faulty (alone or in a pair)", "1",
                                  type="Boolean"))
    t, x, zs, u, p = symbols({"z": len(discrete), "u": _M, "p": len(parameters)})
    P = Named(parameters, p)
    z_next = _update(t, zs, u, P)
    st = Named(discrete, zs)
    zhat = ca.vertcat(*[ca.if_else(P["accommodate"] > 0.5, u[c] - st[f"shift[{c + 1}]"], u[c])
                        for c in range(_M)])
    y = ca.vertcat(st["alarm_s"], st["sensor_s"], st["T_s"], P["T_threshold"], st["Q_s"], P["Q_threshold"],
                   st.vector("DF_s", _M), zhat, st.vector("faulty_s", _M))
    description = ("PCA parity-space sensor FDI (Gu, Meng, Cook 2000): chi-square test of the "
                   "whitened parity vector, GLR isolation (single channels and pairs), safe "
                   "reconstruction of the isolated channel; optional dynamic PCA and start-up hold-off")
    if placeholder:
        description += ("; PLACEHOLDER model from a synthetic distribution: load "
                        "build/params/fdi_pca.ssv (armcosim fit-fdi)")
    return Block(name="fdi_pca", description=description, parameters=parameters, inputs=inputs,
                 outputs=outputs, discrete_states=discrete, sample_period="Ts", checks=_checks(p, P),
                 **make_functions(t, x, zs, u, p, y=y, z_next=z_next,
                                  z0=ca.DM([v.start for v in discrete])))
