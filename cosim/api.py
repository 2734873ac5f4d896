"""The Python API: load a system, set and override values, simulate.

>>> import cosim                                        # doctest: +SKIP
>>> system = cosim.load("nn")                           # doctest: +SKIP
>>> system.set("sensors.seed", 3)                       # doctest: +SKIP
>>> system.override(t=1.0, target="sensors.fault[1].size", value=0.25)  # doctest: +SKIP
>>> res = system.simulate()                             # doctest: +SKIP
>>> res["plant.q[1]"]                                   # doctest: +SKIP

Scenario names
--------------
``load(name)`` accepts a shipped scenario name (``cosim/scenarios/<name>.ssd``;
see :func:`scenarios`), or a path to an ``.ssd`` or ``.ssp`` file. The
relative ``source`` URIs of a *shipped* scenario (``fmus/arm2dof.fmu``,
``params/nn_theta.ssv``) resolve against the build root
(:func:`cosim.locations.build_root`), as if the scenario file lived
there; those of any other ``.ssd`` resolve against the file's own directory
(the SSP rule), and those of an ``.ssp`` against the archive's root.
"""

from __future__ import annotations

import copy
from pathlib import Path

from .algorithm import ALGORITHMS, make_grid, schedule_events
from .errors import BadFileError, SystemStructureError
from .execution import cached_schedule, execute
from .observers import Results, ResultsWriter, read_results
from .ssp import SystemDescription, read_ssd, read_ssp, write_ssp
from .system import LoadedSystem, build_root, closest, coerce, load_system, parse_value

SCENARIO_DIR = Path(__file__).with_name("scenarios")


def scenarios() -> dict[str, str]:
    """Shipped scenarios: name -> one-line description."""
    out = {}
    for p in sorted(SCENARIO_DIR.glob("*.ssd")):
        out[p.stem] = read_ssd(p, base=build_root()).description
    return out


def _order(names):
    pref = ["pd", "ct_exact", "ct_mismatch", "adaptive", "nn", "fdi_paper", "fdi_model", "fdi_closed_loop"]
    return sorted(names, key=lambda n: (pref.index(n) if n in pref else len(pref), n))


def describe(name_or_path) -> SystemDescription:
    """Read a scenario or system file without opening its FMUs."""
    s = str(name_or_path)
    p = Path(s)
    if s.endswith(".ssp"):
        return read_ssp(p)
    if s.endswith(".ssd"):
        return read_ssd(p)
    shipped = SCENARIO_DIR / f"{s}.ssd"
    if "/" not in s and shipped.is_file():
        return read_ssd(shipped, base=build_root())
    names = _order(p.stem for p in SCENARIO_DIR.glob("*.ssd"))
    raise BadFileError(f"unknown scenario {s!r}{closest(s, names)}; shipped scenarios: {', '.join(names)} "
                       "(or give a path to an .ssd or .ssp file)")


def load(name_or_path) -> "System":
    """Load and check a system (no FMU is instantiated).

    Parameters
    ----------
    name_or_path : str or os.PathLike
        A shipped scenario name, or a path to an ``.ssd`` / ``.ssp`` file.

    Returns
    -------
    System

    Raises
    ------
    cosim.errors.BadFileError, cosim.errors.MissingFileError
        The file cannot be read or parsed.
    cosim.errors.SystemStructureError
        Listing every problem of the system at once.
    """
    desc = describe(name_or_path)
    return System(load_system(desc, slots=shipped_slots(desc)))


def shipped_slots(desc: SystemDescription) -> dict:
    """Component name -> slot for a shipped scenario (its components are held to the slot contracts)."""
    from .contracts import SLOT_NAMES

    if Path(desc.origin).parent.resolve() != SCENARIO_DIR.resolve():
        return {}
    return {c.name: c.name for c in desc.components if c.name in SLOT_NAMES}


class SwapWarning(UserWarning):
    """Something :meth:`System.use` could not carry over to the new FMU (one per parameter)."""


class System:
    """A loaded system ready to simulate (see the module docstring).

    A System can be simulated many times; ``set`` and ``override`` accumulate
    until :meth:`reset`.
    """

    def __init__(self, loaded: LoadedSystem):
        self.loaded = loaded
        self._starts: dict[int, dict] = {}
        self._overrides: list[tuple] = []

    # ---------------------------------------------------------------- info
    @property
    def description(self) -> SystemDescription:
        return self.loaded.description

    @property
    def components(self) -> list[str]:
        return [c.name for c in self.loaded.components]

    def variables(self, component: str, causality: str | None = None) -> list[str]:
        """Variable names of ``component`` (optionally of one causality)."""
        c = self.loaded.components[self.loaded.index(component)]
        return [v.name for v in c.md.variables if causality is None or v.causality == causality]

    def start_value(self, target: str):
        """The start value ``target`` will get (set > binding > FMU default)."""
        ci, var = self.loaded.resolve(target)
        if var.name in self._starts.get(ci, {}):
            return self._starts[ci][var.name]
        return self.loaded.components[ci].starts.get(var.name, var.start)

    # ---------------------------------------------------------------- setup
    def set(self, target: str, value) -> "System":
        """Set a parameter or an input's start value before the run.

        Parameters
        ----------
        target : str
            ``"component.variable"``.
        value : float, int or bool, or str
            A string is parsed by the variable's type (as ``--set`` does).
        """
        ci, var = self.loaded.resolve(target, settable=True)
        where = f"{self.loaded.origin}: set {target}"
        value = parse_value(var, value, where) if isinstance(value, str) else coerce(var, value, where)
        self._starts.setdefault(ci, {})[var.name] = value
        return self

    def override(self, t: float, target: str, value) -> "System":
        """Change a tunable parameter or an input at time ``t`` (s).

        A connected input is disconnected from ``t`` on and held at ``value``.
        Applied at the component's first communication point at or after ``t``.
        """
        ci, var = self.loaded.resolve(target, settable=True)
        if var.causality == "parameter" and var.variability != "tunable":
            raise SystemStructureError(
                f"{self.loaded.origin}: override of {target} at t={t:g}: {target} is a {var.variability} "
                "parameter and cannot change during the run; set it before the run with set()")
        where = f"{self.loaded.origin}: override {target}"
        value = parse_value(var, value, where) if isinstance(value, str) else coerce(var, value, where)
        self._overrides.append((float(t), target, value))
        return self

    def use(self, component: str, fmu) -> "System":
        """Run ``component`` with another FMU (see :mod:`cosim.swap`).

        The system's parameter bindings for the component are re-bound where
        the new FMU has the variable; each one it does not have (and each
        optional connection dropped) is reported as a :class:`SwapWarning`,
        one per parameter. ``set`` values and overrides the new FMU cannot
        take are dropped the same way.

        Parameters
        ----------
        component : str
            Component name, e.g. ``"controller"`` or ``"fdi"``.
        fmu : str or os.PathLike
            An FMI 2.0 or FMI 3.0 co-simulation FMU.

        Raises
        ------
        cosim.errors.SystemStructureError
            The FMU cannot take the component's place (every problem listed).
        """
        import warnings

        from .swap import swap_component

        loaded, notes = swap_component(self.loaded, component, fmu)
        ci = loaded.index(component)
        md = loaded.components[ci].md
        for var in list(self._starts.get(ci, {})):
            if var not in md.by_name:
                del self._starts[ci][var]
                notes.append(f"{component}: set({component}.{var}) dropped: {Path(fmu).name} has no {var!r}")
        keep = []
        for t, target, value in self._overrides:
            comp, _, var = target.partition(".")
            if comp == component and var not in md.by_name:
                notes.append(f"{component}: override of {target} at t={t:g} dropped: {Path(fmu).name} has no {var!r}")
                continue
            keep.append((t, target, value))
        self._overrides = keep
        self.loaded = loaded
        for note in notes:
            warnings.warn(note, SwapWarning, stacklevel=2)
        return self

    def reset(self) -> "System":
        """Forget every ``set`` and ``override``."""
        self._starts.clear()
        self._overrides.clear()
        return self

    def copy(self) -> "System":
        """An independent System sharing the loaded FMUs."""
        s = System(self.loaded)
        s._starts = copy.deepcopy(self._starts)
        s._overrides = list(self._overrides)
        return s

    # ---------------------------------------------------------------- run
    def simulate(self, stop_time=None, step=None, algorithm="gauss-seidel", record=None, out=None,
                 progress=None, *, start_time=None, native=True, timing=False, record_every=1,
                 loops="error", reuse=False) -> Results:
        """Run the system.

        Parameters
        ----------
        stop_time, step : float, optional
            Default: the system's DefaultExperiment and base step.
        algorithm : {"gauss-seidel", "jacobi"}
            See :mod:`cosim.algorithm`.
        record : list of str, optional
            ``component.variable`` names; default every output.
        out : str or os.PathLike, optional
            Also write the results there (CSV, or Parquet for ``.parquet``);
            on a model error or Ctrl-C the partial results are written too.
        progress : bool, optional
            Progress bar (default: on for long runs in a terminal).
        native : bool
            Use the compiled stepping core (default) or the Python loop;
            both give identical results.
        timing : bool
            Measure the time inside each component's fmi2 calls per communication step
            (``Results.timing``, :class:`cosim.observers.ComponentTiming`); off by default.
        record_every : int
            Record every k-th communication point (and the last one), e.g. 10
            for 10 ms rows on a 1 ms base step; the run itself is unchanged.
        loops : {"error", "iterate"}
            An algebraic loop (Gauss-Seidel) is an error naming it, or is
            solved by fixed-point iteration at each communication point.
        reuse : bool
            Run on the FMU instances of an earlier completed run of this system
            (reset with fmi2Reset) and keep them for the next: for many short
            runs, e.g. a campaign's; the results are the same.

        Raises
        ------
        cosim.errors.SystemStructureError
            Bad times or steps, an algebraic loop, bad record names or overrides.
        cosim.errors.ModelError
            An FMU failed or produced a non-finite value; ``.partial`` holds
            the results up to there.
        cosim.execution.Interrupted
            Ctrl-C (a KeyboardInterrupt), with ``.partial``.
        """
        if algorithm not in ALGORITHMS:
            raise SystemStructureError(f"unknown algorithm {algorithm!r}; choose one of {', '.join(ALGORITHMS)}")
        grid = make_grid(self.loaded, start_time, stop_time, step)
        schedule = cached_schedule(self.loaded, algorithm, record, loops)
        schedule_events(self.loaded, schedule, grid, self._overrides)

        # rows stream into out while the run goes; whatever ends the run, out holds them
        sink = ResultsWriter(out, schedule.columns, schedule.column_types) if out is not None else None
        res = execute(self.loaded, schedule, grid, starts=self._starts, native=native, progress=progress,
                      timing=timing, record_every=record_every, sink=sink, reuse=reuse)
        res.meta["algorithm"] = algorithm
        return res

    def initial_inputs(self) -> dict[str, dict]:
        """Every connected input's value at the start time, as this master's initialization
        settles the system: ``{component: {input: value}}`` (in the input's FMI type).

        :meth:`export` binds them as the inputs' start values, so that a master that
        propagates the initial outputs only a few times (Ecos: once per component, a loop
        of more hops stays unsettled) starts from the same consistent point. Empty when the
        system cannot be initialised (then the run says why).
        """
        from .errors import ModelError

        d = self.loaded.description
        steps = [s for s in [d.step_size] + [c.step_size for c in self.loaded.components] if s]
        sources = sorted({f"{c.start_element}.{c.start_connector}" for c in d.connections})
        if not steps or not sources:
            return {}           # no step to run on (the run will ask for one), or nothing connected
        start = d.start_time or 0.0
        try:
            # one period of the slowest component: a run the grid accepts; its first row is the start
            res = self.simulate(start_time=start, stop_time=start + max(steps), record=sources,
                                progress=False)
        except (ModelError, SystemStructureError):
            return {}
        out: dict[str, dict] = {}
        for c in d.connections:
            lc = self.loaded.components[self.loaded.index(c.end_element)]
            var = lc.md.by_name[c.end_connector]
            value = res[f"{c.start_element}.{c.start_connector}"][0]
            if var.type == "Real":
                value = float(value) * (1.0 if c.factor is None else c.factor) + (c.offset or 0.0)
            out.setdefault(c.end_element, {})[c.end_connector] = coerce(
                var, value, f"{d.origin}: initial value of {c.end_element}.{c.end_connector}")
        return out

    def export(self, path) -> Path:
        """Write the system (with this System's ``set`` values) as a self-contained ``.ssp``.

        Each component's parameter set holds its bindings, this System's ``set`` values and
        the initial value of each connected input (:meth:`initial_inputs`).
        """
        desc = copy.deepcopy(self.loaded.description)
        from .ssp import Binding, Connector

        initial = self.initial_inputs()

        connected = {(c.end_element, c.end_connector) for c in desc.connections}
        for comp, lc in zip(desc.components, self.loaded.components):
            comp.path = lc.fmu
            # declare every output and every connected input: libcosim needs a connector for each
            # connected variable, fmpy.ssp records outputs only through connectors, and it would
            # set an unconnected input declared as a connector to 0 at every step (over its binding)
            comp.connectors = [Connector(v.name, v.causality, v.type, v.unit)
                               for v in lc.md.variables if v.type in ("Real", "Integer", "Boolean")
                               and (v.causality == "output"
                                    or (v.causality == "input" and (lc.name, v.name) in connected))]
            # the bindings as loaded (values converted to each variable's FMI type, so other
            # tools set them with the right fmi2Set*), then this System's set() values
            values = {**lc.starts, **self._starts.get(self.loaded.index(lc.name), {}),
                      **initial.get(lc.name, {})}
            comp.bindings = [Binding(values=values)] if values else []
        return write_ssp(desc, path)


__all__ = ["load", "System", "scenarios", "read_results", "Results", "describe", "SwapWarning"]
