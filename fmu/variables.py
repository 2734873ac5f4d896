"""The variable table of an FMU: one list, from which both the C value
references (config.h) and modelDescription.xml are generated, so the two can
never drift apart."""
from __future__ import annotations

from dataclasses import dataclass

#: Extra parameter the toolchain adds to every block with continuous states.
SOLVER_STEP = "solver_step"
SOLVER_STEP_DEFAULT = 1e-3


@dataclass(frozen=True)
class ScalarVariable:
    """One row of the table; ``vr`` is its value reference (0-based, unique)."""

    vr: int
    name: str
    kind: str            # parameter | input | output | state | derivative
    type: str            # Real | Integer | Boolean
    index: int           # position in p, u, y, x or xdot
    description: str
    unit: str
    start: float | None
    tunable: bool = False
    state: int = -1      # continuous state held by this variable, or -1
    derivative_of: int = -1   # state whose derivative this variable is, or -1

    @property
    def causality(self) -> str:
        return {"parameter": "parameter", "input": "input", "output": "output"}.get(self.kind, "local")


class VariableTable:
    """All scalar variables of a block's FMU, in value-reference order.

    Parameters come first (value reference == index in ``p``), then inputs,
    outputs, and local variables for states and derivatives that are not
    outputs.
    """

    def __init__(self, block):
        self.block = block
        self.parameters = list(block.parameters)
        self.solver_step_index = -1
        rows: list[ScalarVariable] = []

        def add(**kw):
            rows.append(ScalarVariable(vr=len(rows), **kw))

        for i, v in enumerate(block.parameters):
            add(name=v.name, kind="parameter", type=v.type, index=i, description=v.description,
                unit=v.unit, start=v.start, tunable=v.tunable)
        if block.states and SOLVER_STEP not in [v.name for v in block.parameters]:
            self.solver_step_index = len(block.parameters)
            add(name=SOLVER_STEP, kind="parameter", type="Real", index=self.solver_step_index,
                description="largest internal RK4 step in co-simulation (a communication step is split "
                            "into whole substeps no longer than this)",
                unit="s", start=SOLVER_STEP_DEFAULT, tunable=False)
        for i, v in enumerate(block.inputs):
            add(name=v.name, kind="input", type=v.type, index=i, description=v.description,
                unit=v.unit, start=v.start)
        output_index = {v.name: i for i, v in enumerate(block.outputs)}
        state_of = {s.name: i for i, s in enumerate(block.states)}
        derivative_of = {s.derivative_name: i for i, s in enumerate(block.states)}
        for i, v in enumerate(block.outputs):
            add(name=v.name, kind="output", type=v.type, index=i, description=v.description,
                unit=v.unit, start=None, state=state_of.get(v.name, -1),
                derivative_of=derivative_of.get(v.name, -1))
        for i, s in enumerate(block.states):
            if s.name not in output_index:
                add(name=s.name, kind="state", type="Real", index=i, description=s.description,
                    unit=s.unit, start=None, state=i, derivative_of=derivative_of.get(s.name, -1))
        for i, s in enumerate(block.states):
            if s.derivative_name not in output_index:
                add(name=s.derivative_name, kind="derivative", type="Real", index=i,
                    description=f"time derivative of {s.name}",
                    unit=s.derivative_unit or _per_second(s.unit), start=None, state=-1, derivative_of=i)
        self.rows = rows
        names = [r.name for r in rows]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"block {block.name}: variable names used twice: {sorted(dup)}")
        self.by_name = {r.name: r for r in rows}

    @property
    def n_parameters(self) -> int:
        return len(self.block.parameters) + (1 if self.solver_step_index >= 0 else 0)

    def parameter_starts(self) -> list[float]:
        return [float(r.start) for r in self.rows if r.kind == "parameter"]

    def input_starts(self) -> list[float]:
        return [float(r.start) for r in self.rows if r.kind == "input"]

    def state_variable(self, i: int) -> ScalarVariable:
        """The variable holding continuous state ``i``."""
        return next(r for r in self.rows if r.state == i)

    def derivative_variable(self, i: int) -> ScalarVariable:
        """The variable holding the derivative of continuous state ``i``."""
        return next(r for r in self.rows if r.derivative_of == i)

    def sample_period_index(self) -> int:
        if not self.block.sample_period:
            return -1
        return self.by_name[self.block.sample_period].index


def _per_second(unit: str) -> str:
    if unit in ("", "1"):
        return "1/s"
    if unit.endswith("/s"):
        return unit + "2"
    return unit + "/s"
