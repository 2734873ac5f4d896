"""The controller blocks against an independent numpy implementation of the arm."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from fmi_harness import harness
from models.controllers import adaptive_block, computed_torque_block, pd_block

PD, CT, AD = pd_block(), computed_torque_block(), adaptive_block()
SIGNALS = ("qd", "dqd", "ddqd", "q", "dq")


# --- independent reference (numpy, written from docs/blocks.md's equations, not from models.arm) ---
def M_ref(q, m1, m2, l1, l2):
    c2 = np.cos(q[1])
    m11 = (m1 + m2) * l1**2 + m2 * l2**2 + 2 * m2 * l1 * l2 * c2
    m12 = m2 * l2**2 + m2 * l1 * l2 * c2
    return np.array([[m11, m12], [m12, m2 * l2**2]])


def Cdq_ref(q, dq, m1, m2, l1, l2):
    h = m2 * l1 * l2 * np.sin(q[1])
    return np.array([-h * (2 * dq[0] * dq[1] + dq[1] ** 2), h * dq[0] ** 2])


def C_ref(q, dq, m1, m2, l1, l2):
    """A C matrix with C q' = Cdq_ref (the Slotine-Li skew form)."""
    h = m2 * l1 * l2 * np.sin(q[1])
    return np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])


def G_ref(q, m1, m2, l1, l2, g):
    c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
    return np.array([(m1 + m2) * g * l1 * c1 + m2 * g * l2 * c12, m2 * g * l2 * c12])


def theta_ref(m1, m2, l1, l2):
    return np.array([m2 * l1 * l2, m2 * l2**2, m2 * l2, (m1 + m2) * l1**2, (m1 + m2) * l1])


def dynamics_in_theta(th, q, dq, v, a, g):
    """M a + C(q, q') v + G written in terms of theta (M11 = th4 + th2 + 2 th1 cos q2, ...)."""
    c1, c2, s2, c12 = np.cos(q[0]), np.cos(q[1]), np.sin(q[1]), np.cos(q[0] + q[1])
    M = np.array([[th[3] + th[1] + 2 * th[0] * c2, th[1] + th[0] * c2], [th[1] + th[0] * c2, th[1]]])
    h = th[0] * s2
    C = np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])
    G = np.array([th[4] * g * c1 + th[2] * g * c12, th[2] * g * c12])
    return M @ a + C @ v + G


def Y_ref(q, dq, v, a, g):
    """Regressor column by column: the dynamics at unit theta vectors (linear in theta)."""
    return np.column_stack([dynamics_in_theta(e, q, dq, v, a, g) for e in np.eye(5)])


def test_regressor_reference_is_consistent_with_the_dynamics():
    """Guards the reference itself: Y(q, q', q', q'') theta = M q'' + C q' + G."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, dq, ddq = rng.normal(size=(3, 2)) * 2
        m1, m2, l1, l2 = rng.uniform(0.3, 3, 4)
        g = rng.uniform(1, 12)
        lhs = Y_ref(q, dq, dq, ddq, g) @ theta_ref(m1, m2, l1, l2)
        rhs = M_ref(q, m1, m2, l1, l2) @ ddq + Cdq_ref(q, dq, m1, m2, l1, l2) + G_ref(q, m1, m2, l1, l2, g)
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-10)


# --- helpers ---------------------------------------------------------------------
def inputs(block, **sig):
    u = np.zeros(len(block.inputs))
    for name, val in sig.items():
        for i in (1, 2):
            u[block.index("u", f"{name}[{i}]")] = val[i - 1]
    return u


def random_signals(rng):
    return {n: rng.normal(size=2) * s for n, s in zip(SIGNALS, (2, 1, 3, 2, 1))}


def random_params(block, rng, overrides=None):
    p = np.array(block.default_vector("p"))
    p = p * rng.uniform(0.5, 1.5, p.size)
    for k, v in (overrides or {}).items():
        p[block.index("p", k)] = v
    return p


def named(block, p):
    return {v.name: p[i] for i, v in enumerate(block.parameters)}


def vec(P, base, n):
    return np.array([P[f"{base}[{i}]"] for i in range(1, n + 1)])


def outputs(block, u, p, x=None, t=0.0):
    x = np.zeros(len(block.states)) if x is None else x
    y = np.array(block.outputs_function(t, x, ca.DM(0, 1), u, p)).ravel()
    return {v.name: y[i] for i, v in enumerate(block.outputs)}


def out_vec(y, base, n=2):
    return np.array([y[f"{base}[{i}]"] for i in range(1, n + 1)])


# --- pd ----------------------------------------------------------------------------
def test_pd_defaults_are_the_paper_gains():
    assert PD.default_vector("p") == [200.0, 200.0, 10.0, 10.0]
    assert [v.name for v in PD.outputs] == ["tau[1]", "tau[2]", "e[1]", "e[2]"]


@pytest.mark.parametrize("seed", range(5))
def test_pd_matches_reference(seed):
    rng = np.random.default_rng(seed)
    sig, p = random_signals(rng), random_params(PD, rng)
    P = named(PD, p)
    y = outputs(PD, inputs(PD, **sig), p)
    e, de = sig["qd"] - sig["q"], sig["dqd"] - sig["dq"]
    np.testing.assert_allclose(out_vec(y, "tau"), vec(P, "Kp", 2) * e + vec(P, "Kv", 2) * de, rtol=1e-13)
    np.testing.assert_allclose(out_vec(y, "e"), e, rtol=1e-15)


# --- computed torque ------------------------------------------------------------
def test_computed_torque_exact_model_with_zero_error_is_inverse_dynamics():
    rng = np.random.default_rng(11)
    for _ in range(10):
        q, dq, ddq = rng.normal(size=(3, 2)) * 2
        y = outputs(CT, inputs(CT, qd=q, dqd=dq, ddqd=ddq, q=q, dq=dq), CT.default_vector("p"))
        true = (2.0, 1.0, 1.0, 1.0)
        expect = M_ref(q, *true) @ ddq + Cdq_ref(q, dq, *true) + G_ref(q, *true, 9.81)
        np.testing.assert_allclose(out_vec(y, "tau"), expect, rtol=1e-13, atol=1e-12)
        np.testing.assert_array_equal(out_vec(y, "e"), 0.0)


@pytest.mark.parametrize("seed", range(5))
def test_computed_torque_matches_reference(seed):
    rng = np.random.default_rng(100 + seed)
    sig = random_signals(rng)
    p = random_params(CT, rng, {"mass_scale": rng.uniform(0.3, 1.2)})
    P = named(CT, p)
    y = outputs(CT, inputs(CT, **sig), p)
    m = [P[k] for k in ("m1_hat", "m2_hat", "l1_hat", "l2_hat")]
    e, de = sig["qd"] - sig["q"], sig["dqd"] - sig["dq"]
    v = sig["ddqd"] + vec(P, "Kv", 2) * de + vec(P, "Kp", 2) * e
    expect = (P["mass_scale"] * M_ref(sig["q"], *m) @ v + Cdq_ref(sig["q"], sig["dq"], *m)
              + G_ref(sig["q"], *m, P["g_hat"]))
    np.testing.assert_allclose(out_vec(y, "tau"), expect, rtol=1e-12)
    np.testing.assert_allclose(out_vec(y, "e"), e, rtol=1e-15)


def test_mass_scale_only_scales_the_inertia_term():
    rng = np.random.default_rng(5)
    sig = random_signals(rng)
    tau = {k: out_vec(outputs(CT, inputs(CT, **sig), random_params(CT, np.random.default_rng(1),
                                                                   {"mass_scale": k})), "tau")
           for k in (0.0, 0.4, 1.0)}
    np.testing.assert_allclose(tau[0.4] - tau[0.0], 0.4 * (tau[1.0] - tau[0.0]), rtol=1e-12)


# --- adaptive ---------------------------------------------------------------------
def adaptive_reference(sig, P, th):
    lam, K, Gam = vec(P, "Lambda", 2), vec(P, "K", 2), vec(P, "Gamma", 5)
    et, det = sig["q"] - sig["qd"], sig["dq"] - sig["dqd"]
    dqr, ddqr = sig["dqd"] - lam * et, sig["ddqd"] - lam * det
    s = det + lam * et
    Y = Y_ref(sig["q"], sig["dq"], dqr, ddqr, P["g"])
    return {"tau": Y @ th - K * s, "e": -et, "s": s, "thdot": -Gam * (Y.T @ s)}


def test_adaptive_defaults_and_initial_state():
    P = named(AD, AD.default_vector("p"))
    np.testing.assert_allclose(vec(P, "theta0", 5), [0.4, 0.4, 0.4, 1.2, 1.2], rtol=1e-15)
    assert (vec(P, "Lambda", 2) == 10).all() and (vec(P, "K", 2) == 50).all()
    assert (vec(P, "Gamma", 5) == 5).all() and P["g"] == 9.81
    assert [s.name for s in AD.states] == [f"theta_hat[{i}]" for i in range(1, 6)]
    assert [s.derivative_name for s in AD.states] == [f"der(theta_hat[{i}])" for i in range(1, 6)]
    rng = np.random.default_rng(2)
    p = random_params(AD, rng)
    x0, _ = AD.initial(0.0, np.zeros(5), ca.DM(0, 1), inputs(AD, **random_signals(rng)), p)
    np.testing.assert_array_equal(np.array(x0).ravel(), vec(named(AD, p), "theta0", 5))


@pytest.mark.parametrize("seed", range(5))
def test_adaptive_matches_reference(seed):
    rng = np.random.default_rng(200 + seed)
    sig, p = random_signals(rng), random_params(AD, rng)
    th = rng.uniform(0, 4, 5)
    P = named(AD, p)
    u = inputs(AD, **sig)
    y = outputs(AD, u, p, x=th)
    ref = adaptive_reference(sig, P, th)
    for k in ("tau", "e", "s"):
        np.testing.assert_allclose(out_vec(y, k), ref[k], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(out_vec(y, "theta_hat", 5), th)
    xdot = np.array(AD.derivatives(0.0, th, ca.DM(0, 1), u, p)).ravel()
    np.testing.assert_allclose(xdot, ref["thdot"], rtol=1e-12, atol=1e-12)
    assert np.abs(xdot).max() > 1e-3          # s != 0 here, so the estimate moves


def test_adaptive_estimate_is_frozen_on_the_sliding_surface():
    rng = np.random.default_rng(7)
    for _ in range(10):
        sig, p = random_signals(rng), random_params(AD, rng)
        lam = vec(named(AD, p), "Lambda", 2)
        sig["dq"] = sig["dqd"] - lam * (sig["q"] - sig["qd"])          # s = 0
        u = inputs(AD, **sig)
        th = rng.uniform(0, 4, 5)
        np.testing.assert_allclose(out_vec(outputs(AD, u, p, x=th), "s"), 0.0, atol=1e-14)
        xdot = np.array(AD.derivatives(0.0, th, ca.DM(0, 1), u, p)).ravel()
        np.testing.assert_allclose(xdot, 0.0, atol=1e-12)


def test_adaptive_with_true_theta_and_zero_error_is_inverse_dynamics():
    rng = np.random.default_rng(9)
    q, dq, ddq = rng.normal(size=(3, 2))
    u = inputs(AD, qd=q, dqd=dq, ddqd=ddq, q=q, dq=dq)
    y = outputs(AD, u, AD.default_vector("p"), x=theta_ref(2, 1, 1, 1))
    true = (2.0, 1.0, 1.0, 1.0)
    expect = M_ref(q, *true) @ ddq + C_ref(q, dq, *true) @ dq + G_ref(q, *true, 9.81)
    np.testing.assert_allclose(out_vec(y, "tau"), expect, rtol=1e-13, atol=1e-12)


# --- the FMUs ---------------------------------------------------------------------


def _fmu_outputs(h, block):
    return dict(zip([v.name for v in block.outputs], h.get(*[v.name for v in block.outputs])))


@pytest.mark.parametrize("name, block", [("pd", PD), ("computed_torque", CT), ("adaptive", AD)])
def test_fmu_outputs_match_the_casadi_functions(build_block, name, block):
    rng = np.random.default_rng(300)
    p = random_params(block, rng)
    with harness(build_block(name)) as h:
        h.fmu.setupExperiment(startTime=0.0)
        h.fmu.enterInitializationMode()
        h.set_values({v.name: p[i] for i, v in enumerate(block.parameters)})
        for trial in range(5):            # parameters are fixed after initialization: vary the inputs
            u = inputs(block, **random_signals(rng))
            h.set_values({v.name: u[i] for i, v in enumerate(block.inputs)})
            if trial == 0:
                h.fmu.exitInitializationMode()
                x = np.array(block.initial(0.0, np.zeros(len(block.states)), ca.DM(0, 1), u, p)[0]).ravel()
            ref = outputs(block, u, p, x=x)
            got = _fmu_outputs(h, block)
            for k in ref:
                assert got[k] == pytest.approx(ref[k], rel=1e-12, abs=1e-12), k


def test_adaptive_fmu_integrates_the_update_law(build_block):
    """Co-simulation: at constant inputs Y and s are constant, so theta_hat is linear in t."""
    rng = np.random.default_rng(400)
    sig, p = random_signals(rng), np.array(AD.default_vector("p"))
    u = inputs(AD, **sig)
    th0 = vec(named(AD, p), "theta0", 5)
    th = th0 + 0.5 * np.array(AD.derivatives(0.0, th0, ca.DM(0, 1), u, p)).ravel()
    with harness(build_block("adaptive")) as h:
        h.fmu.setupExperiment(startTime=0.0)
        h.fmu.enterInitializationMode()
        h.set_values({v.name: u[i] for i, v in enumerate(AD.inputs)})
        h.fmu.exitInitializationMode()
        for k in range(50):
            h.fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
        got = np.array(h.get(*[f"theta_hat[{i}]" for i in range(1, 6)]))
    assert np.abs(got - vec(named(AD, p), "theta0", 5)).max() > 1e-2     # it moved
    np.testing.assert_allclose(got, th, rtol=1e-7, atol=1e-9)
