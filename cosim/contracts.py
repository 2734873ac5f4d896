"""The slot contracts: what an FMU must offer to fill a component of the shipped scenarios.

One definition per slot (``trajectory``, ``controller``, ``plant``, ``sensors``,
``fdi``), as data: ports (name, causality, type, unit, required or optional and
which scenarios connect it), the parameters the scenarios bind, the
communication step the scenarios give the slot and whether a sampled block may
fill it, and the behaviour expected in our loop with its tolerances and why.
It is read by

- the master's load-time checks (:func:`port_problems`, called by
  :func:`cosim.system.load_system` for the components of shipped scenarios and
  for swapped components),
- ``armcosim check-block`` and the pytest plugin (:mod:`cosim.check_block`),
- the generated ``docs/blocks.md`` (:func:`slots`, :meth:`Slot.as_dict`).

Where the names come from
-------------------------
The port and parameter names are the interface of the repository's spec
(``q[1]``, ``fault[2].size``; structured naming, 1-based, SI units). A port is
*required* when every shipped scenario that has the slot connects it, or the
spec makes it part of the common interface (all controller inputs); it is
*optional* when only some scenarios connect it (``needed_by`` names them), or
when it is an extra the evaluation uses if present (``fdi.faulty[k]``,
``sensors.fault_active[k]``). A foreign FMU may lack an optional port: a
scenario connecting one of its *inputs* then drops that connection (and says
so), one connecting an *output* cannot run with it.

Units: a declared unit that differs from the slot's is an error; a missing
unit is a warning (several FMI exporters, pythonfmu among them, write none).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from .errors import BadFileError

SLOT_NAMES = ("trajectory", "controller", "plant", "sensors", "fdi")


@dataclass(frozen=True)
class Port:
    """One port of a slot."""

    name: str
    causality: str          # "input" or "output"
    type: str               # "Real", "Integer" or "Boolean"
    unit: str | None
    description: str
    required: bool = True
    #: for optional ports: the shipped scenarios that connect it
    needed_by: tuple[str, ...] = ()


@dataclass(frozen=True)
class Parameter:
    """A parameter of a slot (its name as the spec fixes it)."""

    name: str
    type: str
    unit: str | None
    description: str
    #: the shipped scenarios that bind it (a missing one is then a warning)
    bound_by: tuple[str, ...] = ()


@dataclass(frozen=True)
class Tolerance:
    """A number the behavioural check holds the FMU to, and why that number."""

    name: str
    value: float
    unit: str
    why: str


@dataclass(frozen=True)
class Behaviour:
    """What the FMU must do in our loop."""

    #: shipped scenarios the check runs in, first one whose connections the FMU takes whole
    scenarios: tuple[str, ...]
    summary: str
    tolerances: tuple[Tolerance, ...] = ()

    def tolerance(self, name: str) -> float:
        return next(t.value for t in self.tolerances if t.name == name)


@dataclass(frozen=True)
class Slot:
    """The contract of one slot (see the module docstring)."""

    name: str
    description: str
    ports: tuple[Port, ...]
    parameters: tuple[Parameter, ...]
    #: communication step the shipped scenarios give the slot (s)
    step: float
    #: may a sampled block (sample-and-hold at the step, feedthrough only at sample instants) fill it
    may_be_sampled: bool
    behaviour: Behaviour
    scenarios: tuple[str, ...] = field(default=())

    @property
    def inputs(self) -> tuple[Port, ...]:
        return tuple(p for p in self.ports if p.causality == "input")

    @property
    def outputs(self) -> tuple[Port, ...]:
        return tuple(p for p in self.ports if p.causality == "output")

    def port(self, name: str) -> Port | None:
        return next((p for p in self.ports if p.name == name), None)

    def as_dict(self) -> dict:
        """Plain data (lists, dicts, strings, numbers), e.g. for a generated document or JSON."""
        return asdict(self)


# ---------------------------------------------------------------- the data
ALL = ("pd", "ct_exact", "ct_mismatch", "adaptive", "nn", "fdi_paper", "fdi_model", "fdi_closed_loop")
FDI = ("fdi_paper", "fdi_model", "fdi_closed_loop")
JOINT = (1, 2)
_UNIT = {"q": "rad", "dq": "rad/s", "ddq": "rad/s2", "qd": "rad", "dqd": "rad/s", "ddqd": "rad/s2"}
_WHAT = {"q": "angle", "dq": "velocity", "ddq": "acceleration"}
_Z = [("q", 1), ("q", 2), ("dq", 1), ("dq", 2), ("ddq", 1), ("ddq", 2)]


def _joint_ports(base, causality, what, **kw):
    return tuple(Port(f"{base}[{i}]", causality, "Real", _UNIT.get(base, "N.m"), f"{what} of joint {i}", **kw)
                 for i in JOINT)


def _params(base, n, unit, what, bound_by=(), type_="Real"):
    return tuple(Parameter(f"{base}[{i}]", type_, unit, f"{what} {i}", bound_by) for i in range(1, n + 1))


_TRAJECTORY = Slot(
    "trajectory", "the desired path: joint angles, velocities and accelerations",
    ports=(*_joint_ports("qd", "output", "desired angle"), *_joint_ports("dqd", "output", "desired velocity"),
           *_joint_ports("ddqd", "output", "desired acceleration"),
           Port("xd", "output", "Real", "m", "desired tip x", required=False),
           Port("yd", "output", "Real", "m", "desired tip y", required=False)),
    parameters=tuple(Parameter(n, "Real", u, d) for n, u, d in (
        ("xc", "m", "ellipse centre x"), ("yc", "m", "ellipse centre y"), ("a", "m", "semi-axis along x"),
        ("b", "m", "semi-axis along y"), ("omega", "rad/s", "angular rate along the ellipse"),
        ("elbow", "1", "elbow branch, +1 or -1"), ("l1", "m", "length of link 1"), ("l2", "m", "length of link 2"))),
    step=0.001, may_be_sampled=False, scenarios=ALL,
    behaviour=Behaviour(
        ("pd",), "dqd and ddqd are the time derivatives of qd and dqd (central differences over the 1 ms "
                 "communication points), so the path is continuous (qd[1] unwrapped through +-pi); a path "
                 "other than ours is a warning (the scenarios' initial states are computed from ours)",
        (Tolerance("derivative", 1e-3, "rad/s per rad/s (and rad/s2)",
                   "central differences at 1 ms are exact to h^2/6 |q'''| (about 1e-6 on our ellipse); 1e-3 "
                   "relative to the largest derivative still catches a wrong sign, a wrong scale or a jump"),
         Tolerance("same_path", 1e-6, "rad", "our ellipse reproduced to rounding; above it the path differs"))),
)

_CONTROLLER = Slot(
    "controller", "joint torque from desired and measured motion",
    ports=(*_joint_ports("qd", "input", "desired angle"), *_joint_ports("dqd", "input", "desired velocity"),
           *_joint_ports("ddqd", "input", "desired acceleration"), *_joint_ports("q", "input", "measured angle"),
           *_joint_ports("dq", "input", "measured velocity"), *_joint_ports("tau", "output", "torque command"),
           Port("e[1]", "output", "Real", "rad", "tracking error qd - q of joint 1", required=False),
           Port("e[2]", "output", "Real", "rad", "tracking error qd - q of joint 2", required=False)),
    parameters=(*_params("Kp", 2, "N.m/rad", "proportional gain of joint", ("pd", "ct_exact", "ct_mismatch")),
                *_params("Kv", 2, "N.m.s/rad", "derivative gain of joint", ("pd", "ct_exact", "ct_mismatch")),
                Parameter("mass_scale", "Real", "1", "factor on the model's mass matrix (computed torque)",
                          ("ct_exact", "ct_mismatch")),
                *_params("theta0", 5, None, "initial regressor parameter", ("adaptive", "nn") + FDI)),
    step=0.001, may_be_sampled=True, scenarios=ALL,
    behaviour=Behaviour(
        ("pd",), "in the pd set-up (plant started on the path, the scenario's gains bound where the FMU has "
                 "them) the arm stays near the path over the whole lap",
        (Tolerance("max_error", 20.0, "deg",
                   "max |qd - q| per joint over the lap; the paper's PD (Kp 200, Kv 10), the weakest controller "
                   "we ship, peaks at 13.4 deg on q1 (0.49 s) and ends at 7.5 deg: the bound is 1.5x that peak, so "
                   "a controller in this slot tracks at least about as well as the paper's PD"),)),
)

_PLANT = Slot(
    "plant", "the 2-DOF arm: joint motion from actuator and disturbance torques",
    ports=(*_joint_ports("tau", "input", "actuator torque"),
           *_joint_ports("d", "input", "disturbance torque", required=False),
           *_joint_ports("q", "output", "angle"), *_joint_ports("dq", "output", "velocity"),
           *_joint_ports("ddq", "output", "acceleration"),
           Port("x", "output", "Real", "m", "tip x", required=False),
           Port("y", "output", "Real", "m", "tip y", required=False)),
    parameters=(*_params("q0", 2, "rad", "initial angle of joint", ALL),
                *_params("dq0", 2, "rad/s", "initial velocity of joint", ALL),
                *(Parameter(n, "Real", u, d) for n, u, d in (
                    ("m1", "kg", "point mass at the tip of link 1"), ("m2", "kg", "point mass at the tip of link 2"),
                    ("l1", "m", "length of link 1"), ("l2", "m", "length of link 2"),
                    ("g", "m/s2", "gravity")))),
    step=0.001, may_be_sampled=False, scenarios=ALL,
    behaviour=Behaviour(
        ("pd",), "driven open loop by the torques our PD commands in the pd scenario, from the pd scenario's "
                 "initial state, it moves like our arm2dof over the first second",
        (Tolerance("horizon", 1.0, "s", "long enough for gravity and coupling to act, short enough that the "
                                        "open-loop arm (a double pendulum) does not amplify rounding"),
         Tolerance("q", 1e-3, "rad",
                   "max |q - q_ours|: two correct integrators of the same equations agree far closer (our RK4 at "
                   "1 ms against 0.1 ms: 5e-13 rad), while m2 off by 1 % gives 0.036 rad and g = 9.80665 "
                   "instead of the spec's 9.81 already 1.2e-3 rad (measured)"),
         Tolerance("dq", 1e-2, "rad/s", "max |dq - dq_ours|, the same argument one derivative up"))),
)

_SENSORS = Slot(
    "sensors", "measurement z = [q1, q2, dq1, dq2, ddq1, ddq2] with noise and injected faults",
    ports=(*_joint_ports("q", "input", "true angle"), *_joint_ports("dq", "input", "true velocity"),
           *_joint_ports("ddq", "input", "true acceleration"),
           *(Port(f"z[{k}]", "output", "Real", _UNIT[s], f"measured {_WHAT[s]} of joint {i}")
             for k, (s, i) in enumerate(_Z, 1)),
           *(Port(f"fault_active[{k}]", "output", "Boolean", None, f"a fault is active on channel {k} (truth)",
                  required=False) for k in range(1, 7))),
    parameters=(*(Parameter(f"fault[{i}].{f}", t, u, f"fault slot {i}: {d}", FDI)
                  for i in range(1, 5) for f, t, u, d in (
                      ("sensor", "Integer", None, "channel 0..6 (0 = unused)"),
                      ("kind", "Integer", None, "1 bias, 2 drift, 3 stuck, 4 gain"),
                      ("size", "Real", None, "size"), ("t_on", "Real", "s", "start"),
                      ("t_off", "Real", "s", "end"))),
                Parameter("Ts", "Real", "s", "sample period"), Parameter("seed", "Integer", None, "noise seed"),
                *_params("sigma", 6, None, "noise std of channel")),
    step=0.01, may_be_sampled=True, scenarios=FDI,
    behaviour=Behaviour(
        ("fdi_paper",), "in fdi_paper, z measures the plant: on channels without an active fault the residual "
                        "z - [q, dq, ddq] is noise of about the spec's size; each of the paper's bias faults "
                        "shows on its channel with its size",
        (Tolerance("noise_rms", 5.0, "x spec sigma",
                   "residual RMS per channel at most 5x the spec's noise std (1e-3 rad, 5e-3 rad/s, 5e-2 rad/s2): "
                   "a sensor that measures something else, or adds far more noise, fails"),
         Tolerance("fault_size", 0.2, "relative",
                   "mean residual on the faulted channel within 20 % of the bias inside its window "
                   "(the noise averages out over ~100 samples to under 1 % of the smallest bias)"))),
)

_DET_UNIT = {1: "rad", 2: "rad", 3: "rad/s", 4: "rad/s", 5: "rad/s2", 6: "rad/s2"}
_FDI = Slot(
    "fdi", "sensor fault detection and isolation from the measurements",
    ports=(*(Port(f"z[{k}]", "input", "Real", _DET_UNIT[k], f"measurement channel {k}") for k in range(1, 7)),
           *_joint_ports("tau", "input", "commanded torque", required=False, needed_by=("fdi_model", "fdi_closed_loop")),
           Port("alarm", "output", "Boolean", None, "a fault is detected"),
           Port("sensor", "output", "Integer", None, "the most likely faulty channel, 0 = none"),
           *(Port(f"faulty[{k}]", "output", "Boolean", None, f"channel {k} is judged faulty", required=False)
             for k in range(1, 7)),
           *(Port(n, "output", "Real", "1", d, required=False) for n, d in (
               ("T", "detection statistic"), ("T_limit", "its limit"), ("Q", "squared prediction error"),
               ("Q_limit", "its limit"))),
           *(Port(f"DF[{k}]", "output", "Real", "1", f"isolation decision function of channel {k}", required=False)
             for k in range(1, 7)),
           *(Port(f"zhat[{k}]", "output", "Real", _DET_UNIT[k], f"accommodated measurement {k}", required=False,
                  needed_by=("fdi_closed_loop",) if k <= 4 else ()) for k in range(1, 7))),
    parameters=(Parameter("accommodate", "Boolean", None, "replace the isolated channel in zhat (false: zhat = z)"),),
    step=0.01, may_be_sampled=True, scenarios=FDI,
    behaviour=Behaviour(
        ("fdi_model", "fdi_paper"),
        "in the paper's fault pattern (fdi_model when the detector takes the torque, else fdi_paper; the "
        "scenario's fitted parameters bound where the FMU has them) it alarms on most faulty samples, and on "
        "the same lap without faults it stays within the paper's false-alarm level",
        (Tolerance("false_alarm", 0.10, "per sample",
                   "alarm rate on the fault-free lap after the 1 s start-up transient: the paper's alpha = 0.1 "
                   "(our fdi_pca at alpha 0.1 measures 0.053, fdi_model 0)"),
         Tolerance("detection", 0.5, "per sample",
                   "share of the faulty samples (three bias faults, 314 samples) with the alarm on: a detector "
                   "must catch at least half of the paper's pattern (fdi_pca catches all, fdi_model 0.97); a "
                   "fault never detected at all is a warning"),
         Tolerance("transient", 1.0, "s", "start-up transient excluded from the false-alarm rate"))),
)

_SLOTS = {s.name: s for s in (_TRAJECTORY, _CONTROLLER, _PLANT, _SENSORS, _FDI)}


def slots() -> dict[str, Slot]:
    """Every slot contract, by slot name (in the order of the scenarios' data flow).

    Returns
    -------
    dict of str to Slot
        ``Slot.as_dict()`` turns one into plain data (e.g. for ``docs/blocks.md``).
    """
    return dict(_SLOTS)


def slot(name: str) -> Slot:
    """The contract of slot ``name`` (raises :class:`cosim.errors.BadFileError` naming the slots)."""
    try:
        return _SLOTS[name]
    except KeyError:
        raise BadFileError(f"unknown slot {name!r}; slots: {', '.join(SLOT_NAMES)}") from None


# ---------------------------------------------------------------- checking an FMU's ports
@dataclass
class PortFinding:
    """One finding of :func:`check_ports`: ``level`` is "error" or "warning"."""

    level: str
    port: str
    message: str


def check_ports(contract: Slot, md) -> list[PortFinding]:
    """Compare a model description's variables with a slot's ports.

    Parameters
    ----------
    contract : Slot
    md : cosim.fmu_file.ModelDescription

    Returns
    -------
    list of PortFinding
        Errors: a required port missing; a port of the slot with another causality
        or type; a declared unit that differs. Warnings: a missing unit; an input
        without a start value.
    """
    out = []
    for p in contract.ports:
        v = md.by_name.get(p.name)
        if v is None:
            if p.required:
                unit = f", {p.unit}" if p.unit else ""
                out.append(PortFinding("error", p.name, f"no {p.causality} {p.name!r} ({p.type}{unit}: "
                                                        f"{p.description})"))
            continue
        if v.causality != p.causality:
            out.append(PortFinding("error", p.name, f"{p.name!r} is {v.causality}, the slot needs an {p.causality}"))
        if v.type != p.type:
            out.append(PortFinding("error", p.name, f"{p.name!r} is {v.type}, the slot needs {p.type}"))
        if p.unit and v.unit and v.unit != p.unit:
            out.append(PortFinding("error", p.name, f"{p.name!r} has unit {v.unit!r}, the slot needs {p.unit!r}"))
        elif p.unit and not v.unit and v.type == "Real":
            out.append(PortFinding("warning", p.name, f"{p.name!r} declares no unit (the slot's is {p.unit!r})"))
        if v.causality == "input" and v.start is None:
            out.append(PortFinding("warning", p.name, f"input {p.name!r} has no start value (FMI 2 requires one)"))
    return out


def port_problems(contract: Slot, md, where: str) -> list[str]:
    """The errors of :func:`check_ports` as load-time problem lines (for :mod:`cosim.system`)."""
    return [f"{where}: does not fill the {contract.name} slot: {f.message}"
            for f in check_ports(contract, md) if f.level == "error"]


def fold_names(names) -> list[str]:
    """Fold indexed names into one entry per array, in first-seen order.

    ``["mean[1]", ..., "mean[6]", "P[1,1]", ..., "P[6,3]", "alpha"]`` ->
    ``["mean[1..6]", "P[1..6,1..3]", "alpha"]``; an array with holes is listed
    element by element.
    """
    import itertools
    import re

    groups: dict[str, list] = {}
    for n in names:
        m = re.fullmatch(r"(.*)\[(\d+(?:,\d+)*)\]", n)
        key, idx = (m.group(1), tuple(int(i) for i in m.group(2).split(","))) if m else (n, None)
        groups.setdefault(key, []).append(idx)
    out = []
    for key, idx in groups.items():
        if idx == [None]:
            out.append(key)
            continue
        dims = {len(i) for i in idx if i is not None}
        if None not in idx and len(dims) == 1 and len(idx) > 1:
            ranges = [range(min(i[d] for i in idx), max(i[d] for i in idx) + 1) for d in range(dims.pop())]
            if sorted(idx) == list(itertools.product(*ranges)):
                out.append(f"{key}[{','.join(f'{r.start}..{r.stop - 1}' for r in ranges)}]")
                continue
        out += [key if i is None else f"{key}[{','.join(map(str, i))}]" for i in idx]
    return out


__all__ = ["Slot", "Port", "Parameter", "Behaviour", "Tolerance", "slots", "slot", "check_ports",
           "port_problems", "PortFinding", "SLOT_NAMES", "fold_names"]
