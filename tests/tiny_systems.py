"""Tiny FMUs for the master's tests (gain, integrator, ramp, sampler, ...),
and a helper writing small SSP systems of them. Also importable by the other
tests/test_cosim_*.py files."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import pytest

from cosim.ssp import Component, Connection, SystemDescription, write_ssd
from fmu.build import build_fmu
from models.block import Block, Variable, State, make_functions, symbols


def ramp_block():
    """y = rate * t (no inputs)."""
    params = [Variable("rate", "slope", "1", 1.0, tunable=True)]
    t, x, z, u, p = symbols({"p": 1})
    f = make_functions(t, x, z, u, p, y=p[0] * t)
    return Block("ramp", "y = rate * t", params, [], [Variable("y", "ramp value")], **f)


def gain_block():
    """y = k * u (direct feedthrough)."""
    params = [Variable("k", "gain", "1", 2.0, tunable=True)]
    t, x, z, u, p = symbols({"u": 1, "p": 1})
    f = make_functions(t, x, z, u, p, y=p[0] * u[0])
    return Block("gain", "y = k u", params, [Variable("u", "input")], [Variable("y", "output")], **f)


def integrator_block():
    """x' = u, y = x (no feedthrough)."""
    params = [Variable("x0", "initial state", "1", 0.0)]
    t, x, z, u, p = symbols({"x": 1, "u": 1, "p": 1})
    f = make_functions(t, x, z, u, p, xdot=u[0], y=x[0], x0=p[0])
    return Block("integrator", "x' = u", params, [Variable("u", "input")], [Variable("y", "state")],
                 states=[State("xs", "state")], **f)


def sampler_block():
    """Sample-and-hold of u every Ts; y holds the sample (feedthrough at sample instants)."""
    params = [Variable("Ts", "sample period", "s", 0.01)]
    t, x, z, u, p = symbols({"z": 1, "u": 1, "p": 1})
    f = make_functions(t, x, z, u, p, y=z[0], z_next=u[0], z0=u[0])
    return Block("sampler", "sample and hold", params, [Variable("u", "input")], [Variable("y", "held sample")],
                 discrete_states=[Variable("zs", "held sample")], sample_period="Ts", **f)


def sqrt_block():
    """x' = sqrt(T - t): the state turns NaN after t = T (doStep fails); y2 = sqrt(T2 - t) is NaN after T2."""
    params = [Variable("T", "time the state fails", "s", 10.0), Variable("T2", "time y2 turns NaN", "s", 10.0)]
    t, x, z, u, p = symbols({"x": 1, "p": 2})
    f = make_functions(t, x, z, u, p, xdot=ca.sqrt(p[0] - t), y=ca.vertcat(x[0], ca.sqrt(p[1] - t)),
                       x0=ca.SX(1, 1))
    return Block("sqrtblk", "fails on purpose", params, [], [Variable("y", "state"), Variable("y2", "sqrt")],
                 states=[State("xs", "state")], **f)


def sum_block():
    """y = k * u1 + u2 (direct feedthrough from both)."""
    params = [Variable("k", "gain on u1", "1", 1.0, tunable=True)]
    t, x, z, u, p = symbols({"u": 2, "p": 1})
    f = make_functions(t, x, z, u, p, y=p[0] * u[0] + u[1])
    return Block("sum2", "y = k u1 + u2", params, [Variable("u1", "input 1"), Variable("u2", "input 2")],
                 [Variable("y", "output")], **f)


BLOCKS = {"sum2": sum_block, "ramp": ramp_block, "gain": gain_block, "integrator": integrator_block,
          "sampler": sampler_block, "sqrtblk": sqrt_block}


@pytest.fixture(scope="session")
def tiny_fmus(tmp_path_factory):
    """name -> path of each tiny FMU (built once per session)."""
    out = tmp_path_factory.mktemp("tiny_fmus")
    return {name: build_fmu(make(), out) for name, make in BLOCKS.items()}


def system_file(path, fmus, components, connections, *, stop=1.0, step=0.01, steps=None, bindings=None,
                breaks=()):
    """Write a small .ssd: components = {name: fmu key}, connections = ["a.y -> b.u", ...]."""
    comps = []
    for name, key in components.items():
        c = Component(name, str(Path(fmus[key]).resolve()), step_size=(steps or {}).get(name))
        if bindings and name in bindings:
            from cosim.ssp import Binding

            c.bindings.append(Binding(values=bindings[name]))
        comps.append(c)
    conns = []
    for spec in connections:
        a, b = [s.strip() for s in spec.split("->")]
        (ae, ac), (be, bc) = a.split(".", 1), b.split(".", 1)
        conns.append(Connection(ae, ac, be, bc, break_loop=spec in breaks))
    desc = SystemDescription("test", comps, conns, stop_time=stop, step_size=step)
    return write_ssd(desc, path)


def standin_build(root, names=("trajectory", "adaptive", "arm2dof", "sensors", "fdi_pca", "fdi_model")):
    """A build root with the shipped FMUs and stand-in parameter sets (true theta,
    the detectors' default parameters), so the fdi scenarios run before training."""
    import shutil

    from cosim.ssv import write_ssv

    from workflows.artifacts import ensure
    root = Path(root)
    (root / "fmus").mkdir(parents=True, exist_ok=True)
    (root / "params").mkdir(exist_ok=True)
    for name in names:
        shutil.copy(ensure(f"fmu:{name}"), root / "fmus" / f"{name}.fmu")
    write_ssv(root / "params" / "nn_theta.ssv", {f"theta0[{i}]": v for i, v in enumerate([1.0, 1, 1, 3, 3], 1)})
    write_ssv(root / "params" / "fdi_pca.ssv", {})
    write_ssv(root / "params" / "fdi_model.ssv", {})
    return root
