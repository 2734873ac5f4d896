"""CasADi's own FMU import (``casadi.DaeBuilder(name, unzipped_dir)``) on every shipped FMU.

For every model-exchange FMU: the ODE and outputs CasADi evaluates through the
binary equal fmpy's ``fmi2GetDerivatives`` / ``fmi2GetReal`` exactly (same
binary, same calls); CasADi's Jacobians (from our ``fmi2GetDirectionalDerivative``)
match central finite differences; a CVODES integrator over the FMU matches
scipy's integration of fmpy's derivatives. Sampled blocks (co-simulation only)
are refused by CasADi with its own clear message.

CasADi quirks worked around here (see docs/INTEROP.md): it reads every output
with ``fmi2GetReal``, so Boolean/Integer outputs are demoted to locals first;
outputs that are also state derivatives (the plant's ``dq``) cannot be asked for
as ``ode`` and ``y`` in one function.
"""
from __future__ import annotations

import ctypes

import numpy as np
import pytest

from fmi_harness import harness, unzipped
from interop_support import cell, fmt

casadi = pytest.importorskip("casadi")

TOOL = "CasADi DaeBuilder"
POINTS = 3
#: finite-difference step (relative) and the agreement demanded of the Jacobians
FD_STEP = 1e-6
JAC_RTOL = 1e-6


def daebuilder(name, path):
    """What a CasADi user writes, plus the demotion of non-Real outputs (CasADi reads them as Real)."""
    dae = casadi.DaeBuilder(name, str(unzipped(path)))
    with harness(path) as h:
        for v in h.md.modelVariables:
            if v.causality == "output" and v.type != "Real":
                dae.set_causality(v.name, "local")
    return dae


def points(dae, rng):
    """Random (t, x, u) near the blocks' operating range."""
    nx, nu = len(dae.x()), len(dae.u())
    for _ in range(POINTS):
        yield rng.uniform(0, 6), rng.uniform(-1, 1, nx), rng.uniform(-1, 1, nu)


class Reference:
    """The same FMU evaluated through fmpy (model exchange, continuous-time mode)."""

    def __init__(self, h, dae, setup=True):
        self.h = h
        self.u_vr = [h.vr[n] for n in dae.u()]
        self.y_vr = [h.vr[n] for n in dae.y()]
        self.nx = len(dae.x())
        if setup:
            h.setup()
        h.fmu.enterContinuousTimeMode()

    def __call__(self, t, x, u):
        self.h.fmu.setTime(float(t))
        xdot = (ctypes.c_double * self.nx)()
        if self.nx:
            self.h.fmu.setContinuousStates((ctypes.c_double * self.nx)(*map(float, x)), self.nx)
        if self.u_vr:
            self.h.fmu.setReal(self.u_vr, list(map(float, u)))
        if self.nx:
            self.h.fmu.getDerivatives(xdot, self.nx)
        return np.array(xdot[:]), np.array(self.h.fmu.getReal(self.y_vr))


def _model_exchange_or_refused(name, path, record_property):
    cell(record_property, TOOL, f"{name}.fmu")
    with harness(path) as h:
        me = h.md.modelExchange is not None
    if not me:
        with pytest.raises(RuntimeError, match="FMU must be of ModelExchange type"):
            casadi.DaeBuilder(name, str(unzipped(path)))
        cell(record_property, TOOL, f"{name}.fmu", "n/a (CS only; refused clearly)")
    return me


def test_ode_and_outputs_equal_fmpy(shipped_fmu, record_property):
    name, path = shipped_fmu
    if not _model_exchange_or_refused(name, path, record_property):
        return
    dae = daebuilder(name, path)
    f = dae.create("f", ["t", "x", "u"], ["ode"])
    g = dae.create("g", ["t", "x", "u"], ["y"])
    with harness(path, kind="ME") as h:
        ref = Reference(h, dae)
        for t, x, u in points(dae, np.random.default_rng(1)):
            xdot, y = ref(t, x, u)
            np.testing.assert_array_equal(np.array(f(t, x, u)).ravel(), xdot)
            np.testing.assert_array_equal(np.array(g(t, x, u)).ravel(), y)


def _fd_jacobian(fun, v, k):
    """Central differences of output ``k`` of ``fun(v)``."""
    cols = []
    for i in range(len(v)):
        d = FD_STEP * max(1.0, abs(v[i]))
        hi, lo = v.copy(), v.copy()
        hi[i] += d
        lo[i] -= d
        cols.append((fun(hi)[k] - fun(lo)[k]) / (2 * d))
    return np.column_stack(cols) if cols else np.zeros((len(fun(v)[k]), 0))


def test_jacobians_match_finite_differences(shipped_fmu, record_property):
    name, path = shipped_fmu
    if not _model_exchange_or_refused(name, path, record_property):
        return
    dae = daebuilder(name, path)
    wrt = [(k, i) for i, k in enumerate(("x", "u")) if getattr(dae, k)()]  # CasADi crashes on empty groups
    outs = [(k, i) for i, k in enumerate(("ode", "y")) if wrt and (dae.x() if k == "ode" else dae.y())]
    # one function per output group: the plant's dq are states' derivatives and outputs at once
    jacs = {o: dae.create(f"J{o}", ["t", "x", "u"], [f"jac_{o}_{k}" for k, _ in wrt]) for o, _ in outs}
    worst, checked = 0.0, 0
    with harness(path, kind="ME") as h:
        ref = Reference(h, dae)
        for t, x, u in points(dae, np.random.default_rng(2)):
            for o, k_out in outs:
                got = jacs[o](t, x, u)
                got = [got] if len(wrt) == 1 else got
                for (k, _), a in zip(wrt, got):
                    if k == "x":
                        b = _fd_jacobian(lambda xx: ref(t, xx, u), x, k_out)
                    else:
                        b = _fd_jacobian(lambda uu: ref(t, x, uu), u, k_out)
                    a = np.array(a)
                    scale = 1.0 + np.max(np.abs(b), initial=0.0)
                    np.testing.assert_allclose(a, b, rtol=JAC_RTOL, atol=JAC_RTOL * scale, err_msg=f"jac_{o}_{k}")
                    worst = max(worst, float(np.max(np.abs(a - b), initial=0.0)) / scale)
                    checked += 1
    what = f"Jacobians = FD to {fmt(worst)}" if checked else "no x, u to differentiate by"
    cell(record_property, TOOL, f"{name}.fmu", f"ode, y = fmpy exactly; {what}")


def test_time_jacobians_are_zero_in_casadi_a_known_limitation(build_block):
    """FMI 2 has no directional derivative by time; CasADi returns 0 instead of differencing.

    Pinned so that docs/INTEROP.md is updated when CasADi changes this.
    """
    path = build_block("trajectory")
    dae = casadi.DaeBuilder("trajectory", str(unzipped(path)))
    jt = np.array(dae.create("Jt", ["t", "x", "u"], ["jac_y_t"])(1.3, [], [])).ravel()
    g = dae.create("g", ["t", "x", "u"], ["y"])
    fd = (np.array(g(1.3 + 1e-6, [], [])) - np.array(g(1.3 - 1e-6, [], []))).ravel() / 2e-6
    assert np.all(jt == 0.0) and np.max(np.abs(fd)) > 0.1


def test_integrator_over_the_fmu_matches_fmpy(shipped_fmu, record_property):
    name, path = shipped_fmu
    if not _model_exchange_or_refused(name, path, record_property):
        return
    from scipy.integrate import solve_ivp
    dae = daebuilder(name, path)
    if not dae.x():
        return  # nothing to integrate: the block has no continuous states
    f = dae.create("f", ["x", "u"], ["ode"])
    x = casadi.MX.sym("x", len(dae.x()))
    rng = np.random.default_rng(3)
    _, x0, u = next(points(dae, rng))
    u = 0.2 * u
    tf = 0.5
    integrator = casadi.integrator("F", "cvodes", {"x": x, "ode": f(x, u)}, 0, tf,
                                   {"abstol": 1e-11, "reltol": 1e-11})
    xf = np.array(integrator(x0=x0)["xf"]).ravel()
    with harness(path, kind="ME") as h:
        ref = Reference(h, dae)
        sol = solve_ivp(lambda t, xx: ref(0.0, xx, u)[0], (0, tf), x0, method="DOP853", rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(xf, sol.y[:, -1], rtol=1e-7, atol=1e-8)
    cell(record_property, TOOL, f"{name}.fmu",
         f"CVODES = scipy to {fmt(float(np.max(np.abs(xf - sol.y[:, -1]))))}")


def test_parameters_set_through_daebuilder_reach_the_fmu(plant_fmu):
    dae = casadi.DaeBuilder("arm2dof", str(unzipped(plant_fmu)))
    dae.set("m2", 1.5)
    f = dae.create("f", ["x", "u"], ["ode"])
    x, u = [0.3, 0.6, 0.1, -0.2], [1.0, 2.0, 0.0, 0.0]
    with harness(plant_fmu, kind="ME") as h:
        h.setup(m2=1.5)
        xdot, _ = Reference(h, dae, setup=False)(0.0, x, u)
    np.testing.assert_array_equal(np.array(f(x, u)).ravel(), xdot)


def test_readme_example_runs_verbatim(plant_fmu, tmp_path, monkeypatch, capsys):
    """The README's linearisation + LQR example, as written there, after ``armcosim build``."""
    import re
    import shutil
    from pathlib import Path
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    code = re.search(r"<!-- casadi-example -->\s*```python\n(.*?)```", readme, re.S).group(1)
    (tmp_path / "build" / "fmus").mkdir(parents=True)
    shutil.copy(plant_fmu, tmp_path / "build" / "fmus" / "arm2dof.fmu")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md (CasADi example)", "exec"), {})
    out = capsys.readouterr().out
    assert "holding torque [41.948  9.147] N.m" in out, out
    residual = float(out.rsplit(":", 1)[1])
    assert residual < 0.01, out
