"""arm2dof.fmu against physics and the FMI contract beyond the generic one."""
from ctypes import c_double

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmi_harness import harness
from models import arm
from models.plant import plant_block

STATE = ["q[1]", "q[2]", "dq[1]", "dq[2]"]


def set_states(fmu, x):
    fmu.setContinuousStates((c_double * len(x))(*x), len(x))


def run(path, n, h, **values):
    with harness(path) as hs:
        hs.setup(**values)
        out = [hs.get(*STATE)]
        for k in range(n):
            hs.fmu.doStep(k * h, h)
            out.append(hs.get(*STATE))
    return np.array(out)


def energy(states, g=0.0):
    q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
    f = ca.Function("E", [q, dq], [arm.kinetic_energy(q, dq, 2, 1, 1, 1) + arm.potential_energy(q, 2, 1, 1, 1, g)])
    return np.array([float(f(s[:2], s[2:])) for s in states])


def test_energy_is_conserved_without_gravity_and_torque(plant_fmu):
    # 20 s at 1 ms, fast swinging start: RK4 drift stays below 1e-9 relative.
    states = run(plant_fmu, 20000, 1e-3, g=0.0, **{"q0[1]": 0.3, "q0[2]": 1.0, "dq0[1]": 1.0, "dq0[2]": -2.0})
    e = energy(states)
    assert np.max(np.abs(e - e[0])) / e[0] < 1e-9


def test_cosimulation_rk4_matches_tight_solve_ivp_with_gravity_and_torque(plant_fmu):
    tau = np.array([12.0, -3.0])
    p = (2.0, 1.0, 1.0, 1.0, 9.81)
    q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
    fd = ca.Function("fd", [q, dq], [arm.forward_dynamics(q, dq, ca.DM(tau), *p)])

    def rhs(t, x):
        return np.concatenate([x[2:], np.array(fd(x[:2], x[2:])).ravel()])

    x0 = np.array([0.2, 0.5, 0.0, 0.0])
    T, h = 2.0, 1e-3
    ref = solve_ivp(rhs, (0, T), x0, method="DOP853", rtol=1e-12, atol=1e-12, t_eval=np.arange(0, T + h / 2, 0.1))
    states = run(plant_fmu, int(round(T / h)), h, **{"q0[1]": 0.2, "q0[2]": 0.5, "tau[1]": tau[0], "tau[2]": tau[1]})
    # 1e-7 rad over 2 s of a fast-falling arm: RK4 at 1 ms, global error O(h^4)
    np.testing.assert_allclose(states[::100], ref.y.T, rtol=0, atol=1e-7)


def test_communication_step_is_split_into_whole_substeps(plant_fmu):
    fine = run(plant_fmu, 100, 1e-3, **{"q0[1]": 0.2, "tau[1]": 5.0})[-1]
    coarse = run(plant_fmu, 10, 1e-2, **{"q0[1]": 0.2, "tau[1]": 5.0})[-1]
    np.testing.assert_allclose(coarse, fine, rtol=0, atol=1e-13)


def test_outputs_match_the_symbolic_block(plant_fmu):
    block = plant_block()
    rng = np.random.default_rng(7)
    with harness(plant_fmu) as hs:
        p = {"m1": 1.7, "m2": 0.8, "l1": 0.9, "l2": 1.2, "g": 9.0, "q0[1]": 0.3, "q0[2]": -0.4,
             "dq0[1]": 0.5, "dq0[2]": 0.1}
        hs.setup(**{k.replace(".", "__"): v for k, v in p.items()})
        for k in range(5):
            u = rng.normal(0, 5, 4)
            hs.set_values(dict(zip(["tau[1]", "tau[2]", "d[1]", "d[2]"], u)))
            names = [v.name for v in block.outputs]
            got = hs.get(*names)
            x = hs.get(*STATE)
            pv = [p[v.name] for v in block.parameters]
            want = np.array(block.outputs_function(0, x, [], u, pv)).ravel()
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)
            hs.fmu.doStep(k * 0.01, 0.01)


def test_directional_derivatives_match_central_differences(plant_fmu):
    with harness(plant_fmu, kind="ME") as hs:
        hs.setup(**{"q0[1]": 0.4, "q0[2]": 0.9, "dq0[1]": -0.3, "dq0[2]": 0.7, "tau[1]": 3.0, "tau[2]": -1.0})
        fmu = hs.fmu
        fmu.enterContinuousTimeMode()
        x0 = np.array(hs.get(*STATE))
        knowns = STATE + ["tau[1]", "tau[2]"]
        unknowns = ["ddq[1]", "ddq[2]", "x", "y", "dq[1]"]
        vk = [hs.vr[n] for n in knowns]
        vu = [hs.vr[n] for n in unknowns]
        eps = 1e-6
        for j, name in enumerate(knowns):
            seed = np.zeros(len(knowns))
            seed[j] = 1.0
            ad = np.array(fmu.getDirectionalDerivative(vu, vk, seed.tolist()))

            def at(delta):
                if j < 4:
                    x = x0.copy()
                    x[j] += delta
                    set_states(fmu, x)
                    val = fmu.getReal(vu)
                    set_states(fmu, x0)
                else:
                    base = fmu.getReal([hs.vr[name]])[0]
                    fmu.setReal([hs.vr[name]], [base + delta])
                    val = fmu.getReal(vu)
                    fmu.setReal([hs.vr[name]], [base])
                return np.array(val)
            fd = (at(eps) - at(-eps)) / (2 * eps)
            np.testing.assert_allclose(ad, fd, rtol=1e-6, atol=1e-7, err_msg=name)


def test_fmu_state_roundtrip_is_bit_identical(plant_fmu):
    with harness(plant_fmu) as hs:
        hs.setup(**{"q0[1]": 0.3, "tau[1]": 4.0})
        for k in range(50):
            hs.fmu.doStep(k * 1e-3, 1e-3)
        state = hs.fmu.getFMUState()
        for k in range(50, 150):
            hs.fmu.doStep(k * 1e-3, 1e-3)
        first = hs.get(*STATE, "ddq[1]")
        hs.fmu.setFMUState(state)
        for k in range(50, 150):
            hs.fmu.doStep(k * 1e-3, 1e-3)
        assert hs.get(*STATE, "ddq[1]") == first
        serialized = hs.fmu.serializeFMUstate(state)
        hs.fmu.freeFMUState(state)
    with harness(plant_fmu, name="fresh") as other:
        other.setup()
        restored = other.fmu.deSerializeFMUstate(serialized)
        other.fmu.setFMUState(restored)
        for k in range(50, 150):
            other.fmu.doStep(k * 1e-3, 1e-3)
        assert other.get(*STATE, "ddq[1]") == first
        other.fmu.freeFMUState(restored)


def test_deserializing_garbage_is_refused(plant_fmu):
    with harness(plant_fmu) as hs:
        hs.setup()
        msg = hs.expect_error(hs.fmu.deSerializeFMUstate, bytes(10))
        assert "is not a serialized state of this FMU" in msg


def test_non_finite_state_discards_the_step_with_its_name(plant_fmu):
    """FMI 2.0: fmi2DoStep returning fmi2Discard puts the slave in StepFailed,
    where the last successful time can be asked for and the master may terminate."""
    import ctypes
    from fmpy.fmi1 import FMICallException
    with harness(plant_fmu) as hs:
        hs.setup(**{"tau[1]": 1e308})   # an acceleration no double holds: the state overflows
        with pytest.raises(FMICallException) as err:
            hs.fmu.doStep(0.0, 1e-3)
        assert err.value.status == 2   # fmi2Discard
        assert "fmi2DoStep: state" in hs.last_error() and "became" in hs.last_error()
        lib = hs.fmu.dll
        last = ctypes.c_double(-1.0)
        lib.fmi2GetRealStatus.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.c_double)]
        assert lib.fmi2GetRealStatus(hs.fmu.component, 2, ctypes.byref(last)) == 0   # fmi2LastSuccessfulTime
        assert last.value == 0.0
        assert "expected state StepComplete but was StepFailed" in hs.expect_error(hs.fmu.doStep, 1e-3, 1e-3)


@pytest.mark.parametrize("name, value", [("m1", 0.0), ("m2", -1.0), ("l1", 0.0), ("l2", -0.5)])
def test_non_physical_parameters_are_refused_by_name(plant_fmu, name, value):
    with harness(plant_fmu) as hs:
        hs.fmu.setupExperiment(startTime=0.0)
        hs.fmu.enterInitializationMode()
        hs.set(**{name: value})
        msg = hs.expect_error(hs.fmu.exitInitializationMode)
        assert f"arm2dof: {name}={value:g}" in msg and "must be positive" in msg


def test_two_instances_in_one_process_are_independent(plant_fmu):
    with harness(plant_fmu, name="a") as a, harness(plant_fmu, name="b") as b:
        a.setup(**{"q0[1]": 0.1})
        b.setup(**{"q0[1]": 0.9})
        for k in range(10):
            a.fmu.doStep(k * 1e-3, 1e-3)
            b.fmu.doStep(k * 1e-3, 1e-3)
        assert a.get("q[1]") != b.get("q[1]")
        np.testing.assert_array_equal(run(plant_fmu, 10, 1e-3, **{"q0[1]": 0.1})[-1][:1], a.get("q[1]"))


def test_model_structure_states_the_true_dependencies(plant_fmu):
    from fmpy import read_model_description
    md = read_model_description(str(plant_fmu))
    name = {v: v.name for v in md.modelVariables}

    def deps(unknowns):
        return {name[u.variable]: sorted(name[d] for d in u.dependencies) for u in unknowns}
    outputs = deps(md.outputs)
    assert outputs["q[1]"] == ["q[1]"]                       # a state: no feedthrough
    assert outputs["dq[2]"] == ["dq[2]"]
    assert outputs["x"] == ["q[1]", "q[2]"]
    assert outputs["ddq[2]"] == ["d[1]", "d[2]", "dq[1]", "dq[2]", "q[1]", "q[2]", "tau[1]", "tau[2]"]
    derivatives = deps(md.derivatives)
    assert derivatives["dq[1]"] == ["dq[1]"]                 # der(q[1]) = dq[1]
    assert set(derivatives) == {"dq[1]", "dq[2]", "ddq[1]", "ddq[2]"}
    state_of = {v.name: v.derivative.name for v in md.modelVariables if v.derivative}
    assert state_of == {"dq[1]": "q[1]", "dq[2]": "q[2]", "ddq[1]": "dq[1]", "ddq[2]": "dq[2]"}
