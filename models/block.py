"""The block description: the one contract between ``models/`` and ``fmu/``.

A :class:`Block` is a plain, FMI-agnostic description of a dynamic system:
named, typed, unit-carrying variables and four CasADi functions with fixed
signatures. ``fmu/`` turns any Block into an FMU without knowing what it models.

Vectors
-------
``t``  time (scalar, s)
``x``  continuous states, ordered as :attr:`Block.states`
``z``  discrete states, ordered as :attr:`Block.discrete_states`
``u``  inputs, ordered as :attr:`Block.inputs`
``p``  parameters, ordered as :attr:`Block.parameters`

Functions (every one takes the named arguments ``t, x, z, u, p`` in that order,
even when a block ignores some of them; empty vectors have size 0)
---------------------------------------------------------------------------
``derivatives(t, x, z, u, p) -> xdot``
    Continuous right-hand side; size of ``x``.
``outputs(t, x, z, u, p) -> y``
    Output values, ordered as :attr:`Block.outputs`.
``update(t, x, z, u, p) -> z_next``
    Discrete update, applied at every sample instant ``t_k = t0 + k * Ts``
    where ``Ts`` is the parameter named by :attr:`Block.sample_period`.
    Semantics (sample-and-hold with feedthrough at the instant): at a
    communication point that is a sample instant the outputs are computed
    with the *updated* discrete state ``update(t_k, x, z, u(t_k), p)``; the
    update is committed when time advances past ``t_k``. So the row recorded
    at ``t_k`` already holds the sample taken at ``t_k``.
``initial(t, x, z, u, p) -> (x0, z0)``
    Initial states from parameters (and start inputs); called when leaving
    initialization mode with ``x`` and ``z`` holding zeros.

Checks
------
:attr:`Block.checks` lists :class:`Check` objects evaluated when leaving
initialization: a function ``(p) -> [violated, a, b, c, ...]``; when
``violated > 0`` initialization fails with ``message % (a, b, c, ...)``
(``%g`` placeholders, at most four values).

Integer and Boolean variables travel as doubles inside the CasADi functions
(0.0/1.0 for Booleans); the FMU exposes them through fmi2Get/SetInteger and
fmi2Get/SetBoolean.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import casadi as ca

VARIABLE_TYPES = ("Real", "Integer", "Boolean")
_PART = r"[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+(,[0-9]+)*\])?"
_NAME = re.compile(rf"^{_PART}(\.{_PART})*$")
FUNCTION_NAMES = ("derivatives", "outputs", "update", "initial")


@dataclass(frozen=True)
class Variable:
    """One scalar port, parameter or discrete state of a block.

    Parameters
    ----------
    name : str
        FMI structured name, 1-based indices (``"q[1]"``, ``"fault[2].size"``).
    description : str
        One line for humans; written into modelDescription.xml.
    unit : str
        SI unit (``"rad"``, ``"N.m"``, ``"rad/s2"``); ``"1"`` if dimensionless.
    start : float
        Start value (parameters, inputs, discrete states).
    type : {"Real", "Integer", "Boolean"}
    tunable : bool
        Parameters only: may be changed between communication steps.
    """

    name: str
    description: str
    unit: str = "1"
    start: float = 0.0
    type: str = "Real"
    tunable: bool = False

    def __post_init__(self):
        if not _NAME.match(self.name):
            raise ValueError(f"variable name {self.name!r} is not a legal FMI structured name")
        if self.type not in VARIABLE_TYPES:
            raise ValueError(f"variable {self.name!r}: type must be one of {VARIABLE_TYPES}, not {self.type!r}")
        if not self.description:
            raise ValueError(f"variable {self.name!r} needs a description")


@dataclass(frozen=True)
class State:
    """A continuous state.

    ``name`` and ``derivative`` may name outputs of the block (then the output
    *is* the state or its derivative, as the plant's ``q`` and ``dq``); any
    other name becomes a local variable. ``derivative`` defaults to
    ``der(<name>)``.
    """

    name: str
    description: str
    unit: str = "1"
    derivative: str | None = None
    derivative_unit: str | None = None

    @property
    def derivative_name(self) -> str:
        return self.derivative or f"der({self.name})"


@dataclass(frozen=True)
class Check:
    """An initialization-time assertion on the parameters (see module doc)."""

    function: ca.Function
    message: str


@dataclass
class Block:
    """A complete, FMI-agnostic description of one block (see module doc)."""

    name: str
    description: str
    parameters: list[Variable]
    inputs: list[Variable]
    outputs: list[Variable]
    derivatives: ca.Function
    outputs_function: ca.Function
    update: ca.Function
    initial: ca.Function
    states: list[State] = field(default_factory=list)
    discrete_states: list[Variable] = field(default_factory=list)
    sample_period: str | None = None
    checks: list[Check] = field(default_factory=list)
    version: str = "1.0"

    def __post_init__(self):
        names = [v.name for v in self.parameters + self.inputs + self.outputs]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"block {self.name}: duplicate variable names {sorted(dup)}")
        nx, nz = len(self.states), len(self.discrete_states)
        nu, ny, npar = len(self.inputs), len(self.outputs), len(self.parameters)
        expect = {
            "derivatives": ([1, nx, nz, nu, npar], [nx]),
            "outputs_function": ([1, nx, nz, nu, npar], [ny]),
            "update": ([1, nx, nz, nu, npar], [nz]),
            "initial": ([1, nx, nz, nu, npar], [nx, nz]),
        }
        for attr, (ins, outs) in expect.items():
            f = getattr(self, attr)
            got_in = [f.size1_in(i) * f.size2_in(i) for i in range(f.n_in())]
            got_out = [f.size1_out(i) * f.size2_out(i) for i in range(f.n_out())]
            if got_in != ins or got_out != outs:
                raise ValueError(
                    f"block {self.name}: {attr} has input sizes {got_in} and output sizes "
                    f"{got_out}, expected {ins} and {outs}")
        if nz and self.sample_period not in [p.name for p in self.parameters]:
            raise ValueError(f"block {self.name}: discrete states need sample_period naming a parameter")

    # convenience for tests and workflows: evaluate with numpy-like arguments
    def index(self, kind: str, name: str) -> int:
        """Position of variable ``name`` in vector ``kind`` ('p', 'u', 'y', 'x', 'z')."""
        table = {"p": self.parameters, "u": self.inputs, "y": self.outputs,
                 "x": self.states, "z": self.discrete_states}[kind]
        for i, v in enumerate(table):
            if v.name == name:
                return i
        raise KeyError(f"block {self.name}: no {kind} variable {name!r}")

    def default_vector(self, kind: str):
        """Start values of parameters ('p'), inputs ('u') or discrete states ('z')."""
        table = {"p": self.parameters, "u": self.inputs, "z": self.discrete_states}[kind]
        return [float(v.start) for v in table]


def make_functions(t, x, z, u, p, *, xdot=None, y=None, z_next=None, x0=None, z0=None):
    """Build the four block functions from CasADi SX/MX expressions.

    Missing pieces default to empty (no states) or identity (``z_next = z``).
    Returns a dict with keys ``derivatives, outputs_function, update, initial``
    ready to splat into :class:`Block`.
    """
    args = [t, x, z, u, p]
    names = ["t", "x", "z", "u", "p"]
    empty = ca.SX(0, 1) if isinstance(t, ca.SX) else ca.MX(0, 1)
    xdot = empty if xdot is None else xdot
    z_next = z if z_next is None else z_next
    x0 = empty if x0 is None else x0
    z0 = empty if z0 is None else z0
    return {
        "derivatives": ca.Function("derivatives", args, [xdot], names, ["xdot"]),
        "outputs_function": ca.Function("outputs", args, [y], names, ["y"]),
        "update": ca.Function("update", args, [z_next], names, ["z_next"]),
        "initial": ca.Function("initial", args, [x0, z0], names, ["x0", "z0"]),
    }


def symbols(block_or_sizes, kind="SX"):
    """Fresh symbols ``t, x, z, u, p`` sized for a block (or a dict of sizes)."""
    S = getattr(ca, kind)
    if isinstance(block_or_sizes, dict):
        s = block_or_sizes
    else:
        b = block_or_sizes
        s = {"x": len(b.states), "z": len(b.discrete_states), "u": len(b.inputs), "p": len(b.parameters)}
    return (S.sym("t"), S.sym("x", s.get("x", 0)), S.sym("z", s.get("z", 0)),
            S.sym("u", s.get("u", 0)), S.sym("p", s.get("p", 0)))


class Named:
    """Read entries of a symbolic vector by variable name.

    >>> P = Named(block.parameters, p)      # doctest: +SKIP
    >>> P["m1"], P.vector("q0", 2)          # doctest: +SKIP
    """

    def __init__(self, variables, vector):
        self._index = {v.name: i for i, v in enumerate(variables)}
        self._vector = vector

    def __getitem__(self, name):
        return self._vector[self._index[name]]

    def vector(self, base: str, n: int):
        """``vertcat(base[1], ..., base[n])``."""
        return ca.vertcat(*[self[f"{base}[{i}]"] for i in range(1, n + 1)])


def vector_variables(base: str, n: int, description: str, unit: str = "1", start=0.0, **kw):
    """Variables ``base[1..n]``; ``start`` a scalar or a sequence of n values;
    ``description`` may contain ``{i}`` for the 1-based index."""
    starts = list(start) if hasattr(start, "__len__") else [start] * n
    return [Variable(f"{base}[{i}]", description.format(i=i), unit, float(starts[i - 1]), **kw)
            for i in range(1, n + 1)]
