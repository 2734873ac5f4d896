"""fdi_model: analytic-redundancy fault detection and isolation on the CasADi arm model.

SYSTEM.md, *fdi_model*. Same outputs as ``fdi_pca`` (``alarm``, ``sensor``,
``T``, ``T_limit``, ``Q``, ``Q_limit``, ``DF[1..6]``, ``zhat[1..6]``) so either
drops into the ``fdi`` slot; inputs are the six measured channels ``z`` and
the commanded torque ``tau``.

Method: a dedicated observer scheme
-----------------------------------
Six extended Kalman filters (:mod:`models.observer`), one per channel ``j``.
Observer ``j`` is driven by the torque balance
``tau = M(q) q'' + C(q, q') q' + G(q) - d`` (the CasADi arm model; the
disturbance ``d`` is one of its states, so an unknown constant disturbance is
estimated, not alarmed) and by every sensor channel *except* ``j``. Its
prediction of ``z_j`` therefore never absorbs a fault on ``j``: a position bias
keeps showing for as long as it lasts, where the kinematic consistency
``q(k) - q(k-1)`` vs. the velocities (:func:`analytic_residuals`) would see it
only at onset.

Per sample ``k`` and channel ``j``: the normalised residual
``nu_j = (z_j - zest_j) / (scale_j sqrt(sigma_j^2 + P_jj))`` (``zest_j`` and
``P_jj`` from observer ``j`` after this sample's other channels), its EWMA
``e_j = (1 - lambda) e_j + lambda nu_j`` (default ``lambda = 1``: none) and the
decision function ``DF_j = e_j^2 (2 - lambda) / lambda`` (chi-square(1) for
white unit residuals; ``scale_j`` from :func:`calibrate_fdi_model`).

- detection: ``T = max_j DF_j`` against ``T_limit``, the chi-square(1)
  quantile at ``alpha / 6`` (Bonferroni over the six channels), so the
  false-alarm rate per sample is at most ``alpha`` (default 2e-4) for
  Gaussian residuals; measured: 2-3e-4 on the nn closed loop (the residuals'
  tails are slightly heavier than Gaussian, so 5e-4 gives 6e-4 to 1.1e-3);
- isolation: ``sensor = argmax_j DF_j`` over the observers that are
  themselves consistent (below);
- ``Q = sum_j DF_j`` against the chi-square(6) quantile at ``alpha``
  (Wilson-Hilferty), reported, not used for the alarm;
- accommodation: ``zhat`` is ``z`` with channel ``sensor`` replaced by its
  dedicated observer's estimate ``zest_sensor``.

Keeping a fault out of the other observers
------------------------------------------
So that only ``DF_j`` rises under a fault on ``j``:

- every update is robust (Huber): a value further than ``gate`` innovation
  std from an observer's prediction pulls it by at most ``gate`` std;
- the channel isolated at the previous sample is *replaced* in every other
  observer by the prior of its own dedicated observer, and its state there is
  freed (``release``) to follow the replacement;
- each observer's consistency ``C_j`` (EWMA of its normalised innovation
  squares, 1 on nominal data) is watched: an observer above ``C_limit`` does
  not take part in isolation and, while an alarm names a consistent observer,
  restarts from that observer's state. This is what handles a fault present
  from the start (the shipped scenario's q2 bias on ``[0, 1.05) s``): every
  observer that used the biased channel contradicts the model, the one without
  it does not;
- observer ``j`` starts with a prior std of ``init_factor`` noise stds on its
  own channel (it may be faulty already) and finds it from the model; a
  position takes about 2 s of motion to be pinned that way (with ``d``
  unknown, an angle offset and a disturbance are told apart only as the
  configuration changes), so position faults in the first 2 s are seen less
  well;
- the end of a fault is recognised by the residual of the isolated channel
  falling at once below ``end_ratio`` of its previous value; observer ``j``
  then restarts its own channel from ``z_j``.

Closed loop on ``zhat``
-----------------------
A controller fed the sampled (accommodated) measurements steps its torque at
every sample instant, so the plant's acceleration jumps there and the sampled
accelerations no longer tell what happened in between. The detector sees
this as roughness of its sampled torque input (the second difference
``tau(k) - 2 tau(k-1) + tau(k-2)``: about 0.003 N.m in the open loop, 2 N.m
with the controller on ``zhat``) and adds an acceleration step of std
``min(jump_gain * rms(roughness), jump_max)`` at each instant to its
observers' kinematics (``jump_max`` for the first two samples, before any
roughness is known).

Timing of the torque
--------------------
The acceleration a plant delivers at a sample instant may have been computed
with the torque of a communication step before or after the sampled command
(a Jacobi master, a loop broken at the detector's torque input): the torque
balance allows for ``tau_timing`` times the torque's change over the last
sample on top of ``sigma_tau``.

Discrete state (all of it held between samples): a sample counter, each
observer's state and covariance, the EWMAs, consistencies, model estimates,
the last two torques and their roughness, and the test outputs. Outputs at a sample instant read the *updated* state
(see :mod:`models.block`); alarms are suppressed for the first ``n_warmup``
samples.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from models import arm, observer
from models.block import Block, Check, Named, Variable, make_functions, symbols, vector_variables

#: Measured channels, in ``z`` order.
CHANNELS = ("q[1]", "q[2]", "dq[1]", "dq[2]", "ddq[1]", "ddq[2]")
UNITS = ("rad", "rad", "rad/s", "rad/s", "rad/s2", "rad/s2")
#: Default noise standard deviations of the six channels (SYSTEM.md, sensors).
SIGMA_DEFAULT = (1e-3, 1e-3, 5e-3, 5e-3, 5e-2, 5e-2)
NZ = observer.NZ
NX = observer.NX


class CalibrationError(ValueError):
    """Fault-free records unusable for calibrating fdi_model."""


def _parameters():
    return ([Variable("m1", "model: point mass at the tip of link 1", "kg", arm.NOMINAL["m1"]),
             Variable("m2", "model: point mass at the tip of link 2", "kg", arm.NOMINAL["m2"]),
             Variable("l1", "model: length of link 1", "m", arm.NOMINAL["l1"]),
             Variable("l2", "model: length of link 2", "m", arm.NOMINAL["l2"]),
             Variable("g", "model: gravitational acceleration", "m/s2", arm.NOMINAL["g"]),
             Variable("Ts", "sample period of the detector", "s", 0.01)]
            + [Variable(f"sigma[{i + 1}]", f"noise std of channel {i + 1} ({CHANNELS[i]})",
                        UNITS[i], SIGMA_DEFAULT[i], tunable=True) for i in range(NZ)]
            + [Variable("sigma_tau", "std of the torque-balance pseudo-measurement "
                        "(sampled command vs. torque the plant saw)", "N.m", 0.05, tunable=True),
               Variable("tau_timing", "share of the torque change over one sample by which "
                        "the torque behind the sampled acceleration may differ from the sampled "
                        "command (0.1: one 1 ms communication step of 10 ms)", "1", 0.1,
                        tunable=True),
               Variable("sigma_jerk", "process noise: std of the joint jerk", "rad/s3", 1000.0,
                        tunable=True),
               Variable("sigma_jump", "process noise: std of the acceleration step at each "
                        "sample instant (a controller fed sampled measurements steps its torque "
                        "there)", "rad/s2", 0.0, tunable=True),
               Variable("jump_gain", "acceleration step std per N.m of the rms second "
                        "difference of the sampled torque (adds to sigma_jump)", "1/kg.m2",
                        10.0, tunable=True),
               Variable("jump_max", "upper bound of the acceleration step std", "rad/s2", 10.0,
                        tunable=True),
               Variable("lambda_rough", "EWMA weight of the newest sample in the torque "
                        "roughness", "1", 0.2, tunable=True),
               Variable("sigma_d", "process noise: disturbance random walk per sample", "N.m",
                        1e-3, tunable=True),
               Variable("d_std0", "prior std of the unknown disturbance torque", "N.m", 5.0),
               Variable("d_release", "std added to the disturbance estimates when a fault ends",
                        "N.m", 0.5, tunable=True),
               Variable("init_factor", "prior std of channel j's initial value in observer j, "
                        "in noise stds of channel j", "1", 30.0),
               Variable("release", "process noise per sample on the state of an isolated "
                        "(excluded) channel in the other observers, in its noise stds", "1", 10.0,
                        tunable=True),
               Variable("gate", "innovation gate: a value further than this many std from an "
                        "observer's prediction is down-weighted to this distance", "1", 4.0,
                        tunable=True),
               Variable("alpha", "false-alarm probability per sample of the detection test",
                        "1", 2e-4, tunable=True),
               Variable("lambda", "EWMA weight of the newest normalised residual (1: none)",
                        "1", 1.0, tunable=True),
               Variable("lambda_c", "EWMA weight of the newest sample in the observers' "
                        "consistency C", "1", 0.2, tunable=True),
               Variable("C_limit", "an observer with consistency C above this is not trusted "
                        "to isolate and is restarted from the isolated channel's observer", "1",
                        3.0, tunable=True),
               Variable("end_ratio", "a fault on the isolated channel is taken as ended when "
                        "its normalised residual falls below this fraction of the previous one",
                        "1", 0.25, tunable=True),
               Variable("n_warmup", "samples at the start with alarms suppressed", "1", 10,
                        "Integer")]
            + [Variable(f"scale[{i + 1}]", f"calibrated std of the normalised residual of "
                        f"channel {i + 1} on fault-free data", "1", 1.0, tunable=True)
               for i in range(NZ)])


def _discrete_states():
    states = [Variable("k", "samples processed so far", "1")]
    for j in range(1, NZ + 1):
        states += vector_variables(f"obs[{j}].x", NX, f"observer {j} (without channel {j}): "
                                   "state {i} of [q, dq, ddq, d]")
        states += [Variable(f"obs[{j}].P[{r},{c}]", f"observer {j}: covariance entry ({r},{c})")
                   for c in range(1, NX + 1) for r in range(1, NX + 1)]
    states += vector_variables("e", NZ, "EWMA of the normalised residual of channel {i}")
    states += vector_variables("zest", NZ, "channel {i} estimated by the observer without it")
    states += vector_variables("DF", NZ, "decision function of channel {i}")
    states += vector_variables("C", NZ, "EWMA of observer {i}'s normalised innovation squares "
                               "per measurement (consistency, 1 on nominal data)")
    states += vector_variables("tau_prev", 2, "commanded torque of joint {i} at the last sample",
                               "N.m")
    states += vector_variables("tau_prev2", 2, "commanded torque of joint {i} two samples back",
                               "N.m")
    states += vector_variables("roughness", 2, "EWMA of the squared second difference of the "
                               "sampled torque of joint {i}", "N.m")
    states += [Variable("T", "detection statistic"), Variable("Q", "sum of decision functions"),
               Variable("alarm", "fault detected"), Variable("sensor", "isolated channel, 0 = none")]
    return states


def _outputs():
    return ([Variable("alarm", "a sensor fault is detected", type="Boolean"),
             Variable("sensor", "isolated faulty channel (1..6), 0 = none", type="Integer"),
             Variable("T", "detection statistic max_j DF_j"),
             Variable("T_limit", "limit of T: chi-square(1) quantile at alpha/6"),
             Variable("Q", "sum of the decision functions"),
             Variable("Q_limit", "limit of Q: chi-square(6) quantile at alpha (Wilson-Hilferty)")]
            + vector_variables("DF", NZ, "decision function of channel {i}")
            + [Variable(f"zhat[{i + 1}]", f"accommodated measurement of channel {i + 1}", UNITS[i])
               for i in range(NZ)])


def _inputs():
    return ([Variable(f"z[{i + 1}]", f"measured {CHANNELS[i]}", UNITS[i]) for i in range(NZ)]
            + vector_variables("tau", 2, "commanded torque at joint {i}", "N.m"))


def limits(alpha):
    """``(T_limit, Q_limit)`` for a per-sample false-alarm level ``alpha`` (SX or float).

    ``T_limit`` is the chi-square(1) quantile at ``alpha / 6``; ``Q_limit`` the
    chi-square(6) quantile at ``alpha`` by the Wilson-Hilferty approximation.
    """
    numeric = not isinstance(alpha, (ca.SX, ca.MX))
    t = 2 * erfinv(1 - alpha / NZ) ** 2
    zq = math.sqrt(2) * erfinv(1 - 2 * alpha)
    k = NZ
    q = k * (1 - 2 / (9 * k) + zq * math.sqrt(2 / (9 * k))) ** 3
    return (float(t), float(q)) if numeric else (t, q)


def erfinv(y):
    """Inverse error function from elementary operations (C99 ``erf``, ``log``, ``exp``).

    C has no ``erfinv`` and CasADi's would not compile in the FMU: Giles'
    (2010) single-precision polynomials, then two Newton steps on ``erf``,
    good to double precision for ``|y| < 1``. Works on floats and SX.
    """
    y = ca.SX(y) if not isinstance(y, (ca.SX, ca.MX)) else y
    w = -ca.log((1 - y) * (1 + y))
    wc = w - 2.5
    pc = 2.81022636e-08
    for c in (3.43273939e-07, -3.5233877e-06, -4.39150654e-06, 0.00021858087,
              -0.00125372503, -0.00417768164, 0.246640727, 1.50140941):
        pc = c + pc * wc
    wt = ca.sqrt(w) - 3
    pt = -0.000200214257
    for c in (0.000100950558, 0.00134934322, -0.00367342844, 0.00573950773,
              -0.0076224613, 0.00943887047, 1.00167406, 2.83297682):
        pt = c + pt * wt
    x = ca.if_else(w < 5, pc, pt) * y
    for _ in range(2):
        x = x - (ca.erf(x) - y) / (2 / math.sqrt(math.pi) * ca.exp(-x**2))
    if isinstance(x, ca.SX) and x.is_constant():
        return float(ca.DM(x))
    return x


def _robust_variance(innovation, prior_var, r, gate):
    """Measurement variance with Huber-type down-weighting beyond ``gate`` std.

    Within the gate the variance is ``r``; beyond it, the innovation variance
    is inflated to ``innovation^2 / gate^2``, so a wild value pulls the
    estimate by at most ``gate`` innovation std (a hard skip instead lets a
    filter that is itself off reject every channel in turn and diverge).
    """
    s = prior_var + r
    return ca.fmax(s, innovation**2 / gate**2) - prior_var


def _prior(j, x, P, first, zin, excluded, jump, par):
    """Prior of the observer without channel ``j`` (0-based) at this sample.

    ``jump`` (2): std of the acceleration step at the last sample instant.
    """
    x0 = ca.vertcat(zin, 0, 0)
    # observer j starts from z_j too, but does not trust it: z_j may already be faulty
    p0 = [par["sigma"][c] * (par["init_factor"] if c == j else 1) for c in range(NZ)]
    P0 = ca.diag(ca.vertcat(*[v**2 for v in p0], par["d_std0"] ** 2, par["d_std0"] ** 2))
    xp, Pp = observer.predict(x, P, par["Ts"], par["sigma_jerk"], par["sigma_d"], jump)
    # the state of a channel isolated as faulty was pinned by faulty values until
    # isolation: free it, so that it can follow its replacement (see _posterior)
    for c in range(NZ):
        if c != j:
            Pp[c, c] += (excluded == c + 1) * (par["release"] * par["sigma"][c]) ** 2
    return ca.if_else(first, x0, xp), ca.if_else(first, P0, Pp)


def _posterior(j, x, P, first, zin, tau, excluded, replacement, par):
    """Measurement updates of observer ``j``: torque balance, then every channel but ``j``.

    Returns the posterior and the mean normalised innovation square of the
    sample (the observer's consistency: about 1 when its model and its
    channels agree).

    The channel isolated at the previous sample (``excluded``, 1-based) is
    replaced by ``replacement = (value, variance)``: the prior of that
    channel's own dedicated observer, which never saw its faulty values.
    """
    nis = []

    def robust(nu, pv, r):
        nis.append(nu**2 / (pv + r))
        return _robust_variance(nu, pv, r, par["gate"])

    x, P = observer.torque_update(x, P, tau, par["sigma_tau_eff"], par["model"], robust)
    for c in range(NZ):
        if c == j:
            continue
        out = excluded == c + 1
        y = ca.if_else(out, replacement[c][0], zin[c])
        r0 = ca.if_else(out, replacement[c][1], par["sigma"][c] ** 2)
        innovation = y - x[c]
        r = robust(innovation, P[c, c], r0)
        h = ca.SX.zeros(1, NX)
        h[c] = 1
        x, P = observer.scalar_update(x, P, innovation, h, r, 1 - first)
    # mean normalised innovation square, 1 for a consistent observer
    return x, P, sum(nis) / len(nis)


def _unpack(zs):
    """Split the discrete-state vector into named pieces."""
    i = 0
    k = zs[i]; i += 1
    obs = []
    for _ in range(NZ):
        x = zs[i:i + NX]; i += NX
        P = ca.reshape(zs[i:i + NX * NX], NX, NX); i += NX * NX
        obs.append((x, P))
    e = zs[i:i + NZ]; i += NZ
    zest = zs[i:i + NZ]; i += NZ
    DF = zs[i:i + NZ]; i += NZ
    C = zs[i:i + NZ]; i += NZ
    tau1, tau2, rough = zs[i:i + 2], zs[i + 2:i + 4], zs[i + 4:i + 6]; i += 6
    T, Q, alarm, sensor = zs[i], zs[i + 1], zs[i + 2], zs[i + 3]
    return {"k": k, "obs": obs, "e": e, "zest": zest, "DF": DF, "C": C, "tau1": tau1,
            "tau2": tau2, "rough": rough, "T": T, "Q": Q, "alarm": alarm, "sensor": sensor}


def _checks(p, P):
    """Initialization checks: the parameters the filters divide by or take roots of."""
    def check(name, violated, message, *values):
        return Check(ca.Function(name, [p], [ca.vertcat(violated, *values)]), message)

    checks = [
        check("sample_period", P["Ts"] <= 0, "fdi_model: Ts=%g s must be positive", P["Ts"]),
        check("alpha", ca.logic_or(P["alpha"] < 1e-15, P["alpha"] >= 0.5),
              "fdi_model: alpha=%g must lie in [1e-15, 0.5) (false alarms per sample)",
              P["alpha"]),
        check("lambda", ca.logic_or(P["lambda"] <= 0, P["lambda"] > 1),
              "fdi_model: lambda=%g must lie in (0, 1] (1: no EWMA)", P["lambda"]),
        check("gate", P["gate"] <= 0, "fdi_model: gate=%g must be positive", P["gate"]),
        check("sigma_tau", P["sigma_tau"] <= 0, "fdi_model: sigma_tau=%g N.m must be positive",
              P["sigma_tau"]),
    ]
    for i in range(1, NZ + 1):
        checks.append(check(f"sigma_{i}", P[f"sigma[{i}]"] <= 0,
                            "fdi_model: sigma[%g]=%g must be positive (the noise std of channel "
                            "%g, as the sensors block has it)", i, P[f"sigma[{i}]"], i))
        checks.append(check(f"scale_{i}", P[f"scale[{i}]"] <= 0,
                            "fdi_model: scale[%g]=%g must be positive (rerun armcosim fit-fdi)",
                            i, P[f"scale[{i}]"]))
    return checks


def _restart_channel(j, x, P, zj, r, when):
    """Restart observer ``j``'s own channel from its measurement ``zj`` (variance ``r``).

    Used when a fault on ``j`` has ended: the observer's estimate may still carry
    what the model could not tell apart (e.g. an angle offset traded against the
    unknown disturbance after a fault present from the start).
    """
    x_new = ca.vertcat(*[zj if i == j else x[i] for i in range(NX)])
    keep = ca.DM.ones(NX, NX)
    keep[j, :] = 0
    keep[:, j] = 0
    unit = ca.DM.zeros(NX, NX)
    unit[j, j] = 1
    return ca.if_else(when, x_new, x), ca.if_else(when, P * keep + unit * r, P)


def _isolate(DF, consistent, T_limit):
    """1-based channel with the largest decision function among consistent observers.

    An observer corrupted by a faulty channel it used (e.g. a fault present from
    the start) may predict its own channel wrongly as well; if no consistent
    observer exceeds the limit, the largest DF overall is named.
    """
    score = [ca.if_else(consistent[j], DF[j], -1) for j in range(NZ)]
    use_score = ca.mmax(ca.vertcat(*score)) > T_limit
    best, top = ca.SX(1), ca.if_else(use_score, score[0], DF[0])
    for j in range(1, NZ):
        v = ca.if_else(use_score, score[j], DF[j])
        best = ca.if_else(v > top, j + 1, best)
        top = ca.fmax(top, v)
    return best


def _restart_inconsistent(post, C, consistent, alarm, sensor):
    """Restart inconsistent observers from the isolated channel's (consistent) observer,
    the one that never used the faulty channel. Returns the observers and consistencies."""
    src_x, src_P = post[0]
    for s in range(1, NZ):
        src_x = ca.if_else(sensor == s + 1, post[s][0], src_x)
        src_P = ca.if_else(sensor == s + 1, post[s][1], src_P)
    source_ok = sum((sensor == s + 1) * consistent[s] for s in range(NZ))
    new_obs, C_next = [], []
    for j in range(NZ):
        reset = alarm * (sensor != j + 1) * (1 - consistent[j]) * source_ok
        new_obs.append((ca.if_else(reset, src_x, post[j][0]), ca.if_else(reset, src_P, post[j][1])))
        C_next.append(ca.if_else(reset, 1, C[j]))
    return new_obs, C_next


def fdi_model_block() -> Block:
    """The model-based detector block (see module docstring)."""
    parameters, inputs, outputs = _parameters(), _inputs(), _outputs()
    discrete = _discrete_states()
    t, x, zs, u, p = symbols({"z": len(discrete), "u": len(inputs), "p": len(parameters)})
    P_, U = Named(parameters, p), Named(inputs, u)
    par = {n: P_[n] for n in ("Ts", "sigma_tau", "sigma_jerk", "sigma_d", "d_std0", "gate",
                              "init_factor", "release", "sigma_jump")}
    par["sigma"] = P_.vector("sigma", NZ)
    par["model"] = tuple(P_[n] for n in ("m1", "m2", "l1", "l2", "g"))
    scale, lam, alpha = P_.vector("scale", NZ), P_["lambda"], P_["alpha"]
    zin, tau = U.vector("z", NZ), U.vector("tau", 2)

    st = _unpack(zs)
    k, sensor_prev = st["k"], st["sensor"]
    first = k < 0.5
    # torque roughness at the sample rate: a controller fed sampled measurements steps its
    # torque at every sample instant, so the acceleration over the interval is not the
    # one sampled at its ends; the steps show as second differences of the sampled torque
    d2 = tau - 2 * st["tau1"] + st["tau2"]
    lam_r = P_["lambda_rough"]
    rough = ca.if_else(k < 1.5, 0, (1 - lam_r) * st["rough"] + lam_r * d2**2)
    # (no second difference yet at the first two samples: assume the worst)
    jump = ca.if_else(k < 1.5, P_["jump_max"],
                      ca.fmin(ca.sqrt(par["sigma_jump"] ** 2 + P_["jump_gain"] ** 2 * rough),
                              P_["jump_max"]))
    # the torque the plant delivered its sampled acceleration with may be a communication
    # step older or newer than the sampled command: allow for that share of its change
    step = ca.if_else(first, 0, P_["tau_timing"] * (tau - st["tau1"]))
    par["sigma_tau_eff"] = ca.sqrt(par["sigma_tau"] ** 2 + step**2)
    priors = [_prior(j, *st["obs"][j], first, zin, sensor_prev, jump, par) for j in range(NZ)]
    replacement = [(priors[c][0][c], priors[c][1][c, c]) for c in range(NZ)]
    post, e_new, zest, DF, C, ended_any = [], [], [], [], [], []
    for j in range(NZ):
        xj, Pj, nis = _posterior(j, *priors[j], first, zin, tau, sensor_prev, replacement, par)
        sd = scale[j] * ca.sqrt(par["sigma"][j] ** 2 + Pj[j, j])
        # end of a fault on j: its residual falls back at once (a bias switched off is a step
        # back towards the model)
        ended = (st["alarm"] * (sensor_prev == j + 1)
                 * (ca.fabs(zin[j] - xj[j]) < P_["end_ratio"] * sd * ca.fabs(st["e"][j])))
        xj, Pj = _restart_channel(j, xj, Pj, zin[j], par["sigma"][j] ** 2, ended)
        ended_any.append(ended)
        post.append((xj, Pj))
        nu = (zin[j] - xj[j]) / (scale[j] * ca.sqrt(par["sigma"][j] ** 2 + Pj[j, j]))
        ej = ca.if_else(first, 0, (1 - lam) * st["e"][j] + lam * nu)
        e_new.append(ej)
        zest.append(xj[j])
        DF.append(ej**2 * (2 - lam) / lam)
        C.append(ca.if_else(first, 1, (1 - P_["lambda_c"]) * st["C"][j] + P_["lambda_c"] * nis))
    T_limit, _ = limits(alpha)
    T = ca.mmax(ca.vertcat(*DF))
    alarm = (k + 1 > P_["n_warmup"]) * (T > T_limit)
    # after a fault every observer's disturbance estimate may have absorbed part of the
    # accommodation error: let it settle again
    free_d = sum(ended_any) * P_["d_release"] ** 2
    post = [(xj, Pj + ca.diag(ca.vertcat(0, 0, 0, 0, 0, 0, free_d, free_d))) for xj, Pj in post]
    consistent = [C[j] <= P_["C_limit"] for j in range(NZ)]
    sensor = alarm * _isolate(DF, consistent, T_limit)
    new_obs, C_next = _restart_inconsistent(post, C, consistent, alarm, sensor)
    z_next = ca.vertcat(k + 1, *[ca.vertcat(xj, ca.vec(Pj)) for xj, Pj in new_obs],
                        *e_new, *zest, *DF, *C_next, tau, st["tau1"], rough, T, sum(DF), alarm,
                        sensor)

    # outputs read the (updated) discrete state; zhat needs the current input
    st = _unpack(zs)
    zest_s, DF_s, T_s, Q_s, alarm_s, sensor_s = (st[n] for n in ("zest", "DF", "T", "Q", "alarm", "sensor"))
    T_lim, Q_lim = limits(alpha)
    zhat = ca.vertcat(*[ca.if_else(sensor_s == j + 1, zest_s[j], zin[j]) for j in range(NZ)])
    y = ca.vertcat(alarm_s, sensor_s, T_s, T_lim, Q_s, Q_lim, DF_s, zhat)

    functions = make_functions(t, x, zs, u, p, y=y, z_next=z_next,
                               z0=ca.DM([v.start for v in discrete]))
    return Block(name="fdi_model",
                 description="model-based sensor FDI: dedicated EKF bank on the CasADi arm model "
                             "(torque balance with estimated disturbance, constant-jerk kinematics)",
                 parameters=parameters, inputs=inputs, outputs=outputs,
                 discrete_states=discrete, sample_period="Ts", checks=_checks(p, P_),
                 **functions)


def analytic_residuals() -> ca.Function:
    """Instantaneous analytic-redundancy residuals between two consecutive samples.

    ``r(z_prev, z, tau, d, Ts, model) -> [r_tau(2), r_dq(2), r_q(2)]`` with
    ``model = [m1, m2, l1, l2, g]``:

    - torque balance ``r_tau = tau + d - M(q) q'' - C(q, q') q' - G(q)`` at sample k;
    - velocity consistency ``r_dq = q'(k) - q'(k-1) - Ts (q''(k) + q''(k-1)) / 2``;
    - position consistency ``r_q = q(k) - q(k-1) - Ts (q'(k) + q'(k-1)) / 2
      + Ts^2 (q''(k) - q''(k-1)) / 12`` (the corrected trapezoid rule).

    All are zero to rounding on noise-free data whose acceleration varies
    linearly over the interval; the observers of :func:`fdi_model_block`
    use the same relations (torque balance as a pseudo-measurement, the
    kinematics as their constant-jerk process model), with memory.
    """
    z0, z1 = ca.SX.sym("z_prev", NZ), ca.SX.sym("z", NZ)
    tau, d, Ts, model = ca.SX.sym("tau", 2), ca.SX.sym("d", 2), ca.SX.sym("Ts"), ca.SX.sym("model", 5)
    q0, dq0, a0 = z0[0:2], z0[2:4], z0[4:6]
    q1, dq1, a1 = z1[0:2], z1[2:4], z1[4:6]
    r_tau = tau + d - arm.inverse_dynamics(q1, dq1, a1, *ca.vertsplit(model))
    r_dq = dq1 - dq0 - Ts * (a1 + a0) / 2
    r_q = q1 - q0 - Ts * (dq1 + dq0) / 2 + Ts**2 * (a1 - a0) / 12
    return ca.Function("analytic_residuals", [z0, z1, tau, d, Ts, model],
                       [ca.vertcat(r_tau, r_dq, r_q)],
                       ["z_prev", "z", "tau", "d", "Ts", "model"], ["r"])


def parameter_vector(block, params=None):
    """Default parameter vector of ``block`` with ``{name: value}`` overrides."""
    p = np.array(block.default_vector("p"))
    for name, value in (params or {}).items():
        p[block.index("p", name)] = value
    return p


def run(block, Z, TAU, params=None, Ts=0.01):
    """Evaluate the detector block over ``R`` sampled runs at once (numpy in, numpy out).

    The discrete update and the outputs are called as an FMU calls them at
    each sample instant (update, then outputs with the updated state).

    Parameters
    ----------
    block : Block
        :func:`fdi_model_block` (or any block with the same ports).
    Z : ndarray, shape (R, n, 6)
        Measured channels at the sample instants.
    TAU : ndarray, shape (n, 2) or (R, n, 2)
        Commanded torque at the sample instants.
    params : dict, optional
        Parameter overrides ``{name: value}``.

    Returns
    -------
    dict
        ``alarm`` (bool), ``sensor`` (int), ``T``, ``Q`` of shape (R, n);
        ``DF``, ``zhat`` of shape (R, n, 6); ``T_limit``, ``Q_limit`` (floats).
    """
    Z = np.asarray(Z, float)
    R, n, _ = Z.shape
    TAU = np.broadcast_to(np.asarray(TAU, float), (R, n, 2))
    p = parameter_vector(block, params)
    upd, outf = block.update.map(R), block.outputs_function.map(R)
    nz, nu = len(block.discrete_states), len(block.inputs)
    zs = np.tile(np.array(block.initial(0, [], np.zeros(nz), np.zeros(nu), p)[1]), (1, R))
    ys = np.empty((n, len(block.outputs), R))
    empty = ca.DM(0, R)
    for k in range(n):
        u = np.vstack([Z[:, k, :].T, TAU[:, k, :].T])
        zs = upd(k * Ts, empty, zs, u, p)
        ys[k] = np.array(outf(k * Ts, empty, zs, u, p))
    ys = ys.transpose(2, 0, 1)
    col = {v.name: i for i, v in enumerate(block.outputs)}
    return {"alarm": ys[:, :, col["alarm"]] > 0.5,
            "sensor": ys[:, :, col["sensor"]].round().astype(int),
            "T": ys[:, :, col["T"]], "Q": ys[:, :, col["Q"]],
            "T_limit": float(ys[0, 0, col["T_limit"]]), "Q_limit": float(ys[0, 0, col["Q_limit"]]),
            "DF": ys[:, :, col["DF[1]"]:col["DF[1]"] + NZ],
            "zhat": ys[:, :, col["zhat[1]"]:col["zhat[1]"] + NZ]}


#: Columns calibrate_fdi_model reads from each record.
Z_COLUMNS = tuple(f"sensors.z[{i}]" for i in range(1, NZ + 1))
TAU_COLUMNS = ("controller.tau[1]", "controller.tau[2]")


def _sampled(record, index, Ts):
    """Columns ``z`` (n x 6) and ``tau`` (n x 2) of one record at the sample instants."""
    for name in ("time",) + Z_COLUMNS + TAU_COLUMNS:
        try:
            record[name]
        except (KeyError, ValueError, IndexError):
            raise CalibrationError(
                f"fdi_model calibration: record {index} has no column {name!r}; record the "
                f"sensors' z[1..6] and the controller's tau[1..2] (fault-free runs)") from None
    t = np.asarray(record["time"], float)
    # keep rows at sample instants only (results may be recorded every communication step)
    phase = np.abs(t / Ts - np.round(t / Ts))
    rows = phase < 1e-6
    if rows.sum() < 2:
        raise CalibrationError(
            f"fdi_model calibration: record {index} has {rows.sum()} rows at multiples of "
            f"Ts = {Ts} s; record at least every Ts")
    z = np.column_stack([np.asarray(record[c], float)[rows] for c in Z_COLUMNS])
    tau = np.column_stack([np.asarray(record[c], float)[rows] for c in TAU_COLUMNS])
    return z, tau


def calibrate_fdi_model(records, base=None) -> dict:
    """Calibrate the residual scales of fdi_model on fault-free records.

    Runs the detector (with ``base`` parameters and unit scales) over each
    record and sets ``scale[j]`` to the RMS of the decision-function root of
    channel ``j`` after warm-up, so that ``DF_j`` has unit mean on nominal
    data and the chi-square limit at ``alpha`` holds as stated (the observers'
    covariances do not know the unmodelled effects: torque sampled at 10 ms,
    the plant's own transients).

    Parameters
    ----------
    records : sequence of mappings
        Fault-free runs, each with columns ``time``, ``sensors.z[1..6]`` and
        ``controller.tau[1..2]`` (dicts of arrays, numpy structured arrays or
        DataFrames), sampled every ``Ts`` (finer rows are subsampled).
    base : dict, optional
        Detector parameters to calibrate for (``Ts``, ``sigma[j]``, ``lambda``...).

    Returns
    -------
    dict
        ``{"scale[j]": value}`` for j = 1..6, ready for an .ssv parameter set.

    Raises
    ------
    CalibrationError
        No records, a record without a needed column, or too few samples.
    """
    base = dict(base or {})
    block = fdi_model_block()
    p = parameter_vector(block, base)
    Ts = float(p[block.index("p", "Ts")])
    n_warm = int(p[block.index("p", "n_warmup")])
    if not records:
        raise CalibrationError("fdi_model calibration: no records given; pass fault-free runs")
    base.update({f"scale[{j}]": 1.0 for j in range(1, NZ + 1)})
    sums, count = np.zeros(NZ), 0
    for i, record in enumerate(records):
        z, tau = _sampled(record, i, Ts)
        if len(z) <= n_warm + 1:
            raise CalibrationError(
                f"fdi_model calibration: record {i} has {len(z)} samples, needs more than "
                f"n_warmup + 1 = {n_warm + 1}; record longer fault-free runs")
        DF = run(block, z[None], tau[None], base, Ts)["DF"][0, n_warm:]
        sums += DF.sum(axis=0)
        count += len(DF)
    return {f"scale[{j + 1}]": float(np.sqrt(sums[j] / count)) for j in range(NZ)}
