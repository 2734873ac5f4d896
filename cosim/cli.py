"""``armcosim`` command line (also ``python -m cosim``): a thin layer over :mod:`cosim.api`.

Own subcommands: ``scenarios``, ``where``, ``run`` (``--use C=FILE.fmu`` swaps a
component), ``export``, ``check-block`` (:mod:`cosim.check_block`). Others are discovered
from the entry-point group ``armcosim.commands``: each entry point is a
``register(subparsers)`` function; one that fails to import is skipped with a
warning on stderr, so a broken workflow never breaks ``run``.

User errors (:class:`cosim.errors.CosimError`, which every workflow error
subclasses: :mod:`workflows.errors`) print one line on stderr and exit 1, from
the one handler in :func:`main`; a bad command line (unknown option, bad value)
one line and exit 2. Output cut short by a closed pipe (``armcosim evaluate r.csv
| head``) ends quietly with exit 141, as a program killed by SIGPIPE would.
Output paths are checked before any work (:mod:`cosim.outputs`): an unknown
extension, a directory where a file goes or a file where a directory goes is
refused, and a directory that has to be created is announced. Ctrl-C keeps
the partial results (with ``--out``) and exits 130; SIGTERM does the same and
exits 143; a second Ctrl-C while the file is finished waits for it.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import signal
import sys
import threading
from importlib import metadata

from .errors import CosimError
from .observers import PROGRESS_DELAY
from .outputs import FIGURES, RESULTS, SSP, OutputDir, OutputFile
from .signals import terminate_like_interrupt


class UsageError(CosimError, ValueError):
    """A bad command line (argparse's complaint, as one line)."""

    exit_code = 2


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (no usage block) and an exception, not an exit."""

    def error(self, message):
        raise UsageError(f"{self.prog}: error: {message} (see {self.prog} --help)")


def _cmd_scenarios(args) -> int:
    from .api import _order, scenarios

    items = scenarios()
    width = max((len(n) for n in items), default=0)
    for name in _order(items):
        print(f"{name:<{width}}  {items[name]}")
    return 0


def _parse_set(system, text: str):
    target, sep, value = text.partition("=")
    if not sep:
        raise CosimError(f"--set {text!r}: expected COMPONENT.VARIABLE=VALUE")
    return target.strip(), value


def _cmd_where(args) -> int:
    from .locations import describe

    print(describe())
    return 0


#: A comma that separates ``--plot`` names (not one inside an index such as ``fdi.V[1,2]``).
_PLOT_SEPARATOR = re.compile(r",(?![^\[]*\])")


def plot_names(values) -> list[str]:
    """The variables of repeated ``--plot`` options, each a name or a comma-separated list.

    >>> plot_names(["plant.q[1],trajectory.qd[1]", "fdi.V[1,2]"])
    ['plant.q[1]', 'trajectory.qd[1]', 'fdi.V[1,2]']
    """
    return [n.strip() for v in values or [] for n in _PLOT_SEPARATOR.split(v) if n.strip()]


def _plot_record(system, names):
    """Check the ``--plot`` names against the system (before the run) and say what to record.

    Returns
    -------
    (record, units)
        The variables to record (None: the default, every output) and each name's unit.

    Raises
    ------
    cosim.errors.SystemStructureError
        For an unknown component or variable, with the closest names.
    """
    from .errors import SystemStructureError

    extra, units = [], {}
    for name in names:
        try:
            _, var = system.loaded.resolve(name)
        except SystemStructureError as exc:
            raise SystemStructureError(f"--plot {name}: {_one_line(str(exc))}") from None
        units[name] = var.unit or ""
        if var.causality != "output":
            extra.append(name)
    if not extra:
        return None, units
    return [f"{c.name}.{v.name}" for c in system.loaded.components for v in c.md.outputs] + extra, units


def _plot_target(args):
    """Where the plot goes: ``--plot-out``, else ``<results>/plots/<system>.png`` (checked now)."""
    from .locations import results_dir
    from .outputs import check_file

    if args.plot_out:
        return args.plot_out
    target = results_dir("plots") / f"{os.path.splitext(os.path.basename(args.system))[0]}.png"
    check_file(target, FIGURES, "figure", "--plot-out")
    return str(target)


def _kept(partial, out) -> str:
    n = len(partial)
    if not out:
        return ""
    return f"; {n} rows (t = {partial.time[0]:g} .. {partial.time[-1]:g} s) kept in {out}" if n else \
        f"; no rows recorded, {out} holds the header only"


def _cmd_run(args) -> int:
    from . import api
    from .errors import ModelError
    from .execution import Interrupted
    from .observers import timing_table

    system = api.load(args.system)
    if args.fmi == 3:
        _use_fmi3(system)
    for text in args.use or []:
        _use(system, text)
    for text in args.set or []:
        target, value = _parse_set(system, text)
        system.set(target, value)
    names = plot_names(args.plot)
    record, units = _plot_record(system, names)
    plot_out = _plot_target(args) if names else None
    print(f"{args.system}: running ({args.algorithm}"
          f"{', python loop' if args.python else ''})", file=sys.stderr, flush=True)
    try:
        res = system.simulate(stop_time=args.stop_time, step=args.step, algorithm=args.algorithm, record=record,
                              out=args.out, progress=args.progress, native=not args.python,
                              record_every=args.record_every, timing=args.timing)
    except Interrupted as exc:
        n = len(exc.partial)
        how = "terminated (SIGTERM)" if exc.terminated else "interrupted"
        print(f"armcosim: {how} at t={exc.partial.time[-1] if n else 0:g}{_kept(exc.partial, args.out)}",
              file=sys.stderr)
        return 143 if exc.terminated else 130
    except ModelError as exc:
        part = exc.partial
        print(f"armcosim: error: {_one_line(str(exc))}{_kept(part, args.out) if part is not None else ''}",
              file=sys.stderr)
        return exc.exit_code
    print(f"{args.system}: {len(res)} rows x {len(res.columns)} columns, t = {res.time[0]:g} .. "
          f"{res.time[-1]:g} s ({res.meta['algorithm']})" + (f" -> {args.out}" if args.out else ""),
          file=sys.stderr)
    if args.timing:
        print(TIMING_NOTE, file=sys.stderr)
        print(timing_table(res.timing), file=sys.stderr)
    if names:
        from .plot import plot_results

        settings = "; ".join(args.set or [])
        title = f"{args.system}" + (f" ({settings})" if settings else "") + f", {res.meta['algorithm']}"
        plot_results(res, names, plot_out, units=units, title=title)
        print(f"plot -> {plot_out}", file=sys.stderr)
    return 0


#: What ``run --timing`` measures (printed above the table).
TIMING_NOTE = ("timing: the wall time inside each component's fmi2 calls, per communication step of it: its "
               "fmi2Get*/fmi2Set* at a point and the fmi2DoStep after them (outputs it computes when they "
               "are read count too), less the clock's own cost per reading; not included: the master's "
               "exchange between FMUs")


def _use_fmi3(system) -> None:
    """``run --fmi 3``: every component running a block of the build root's fmus/ runs its FMI 3 build."""
    from importlib import metadata
    from pathlib import Path

    from .locations import build_root

    fmus = (Path(build_root()) / "fmus").resolve()
    eps = [ep for ep in metadata.entry_points(group="armcosim.artifacts") if ep.name == "ensure"]
    if not eps:
        raise CosimError("--fmi 3: no provider of FMI 3 builds is installed (the armcosim.artifacts entry point); "
                         "build them with `armcosim build --fmi 3` and swap them in with --use")
    ensure = eps[0].load()
    for c in system.loaded.components:
        if c.md.fmi_version.startswith("3"):
            continue
        if Path(c.fmu).resolve().parent != fmus:
            print(f"armcosim: {c.name} keeps {c.fmu} (not a block of the build root, so no FMI 3 build)",
                  file=sys.stderr)
            continue
        system.use(c.name, str(ensure(f"fmu3:{Path(c.fmu).stem}")))


def _use(system, text: str):
    """``--use COMPONENT=FILE.fmu``: swap the FMU; one stderr line per binding it cannot take."""
    import warnings

    from .api import SwapWarning

    component, sep, path = text.partition("=")
    if not sep or not component.strip() or not path.strip():
        raise CosimError(f"--use {text!r}: expected COMPONENT=FILE.fmu")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SwapWarning)
        system.use(component.strip(), path.strip())
    print(f"armcosim: {component.strip()} runs {path.strip()}", file=sys.stderr)
    for w in caught:
        print(f"armcosim: note: {w.message}", file=sys.stderr)


def _cmd_export(args) -> int:
    from . import api

    system = api.load(args.scenario)
    for text in args.set or []:
        system.set(*_parse_set(system, text))
    path = system.export(args.out)
    print(f"{path}", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The parser with cosim's subcommands and every registered workflow command."""
    parser = Parser(prog="armcosim", description="Robot motion control under sensor failure, co-simulated "
                    "as FMI components. Build products and fitted parameter sets go to the build root, "
                    "results to results/ (of the checkout you are in, else of the per-user data "
                    "directory): `armcosim where` shows both.",
                    epilog="`armcosim COMMAND --help` describes each command; the README has a walk-through.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p = sub.add_parser("scenarios", help="list the shipped scenarios, one line each",
                       description="List the shipped scenarios (cosim/scenarios/*.ssd) with what each sets; "
                                   "docs/blocks.md has every value.")
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser("where", help="show where build products, parameter sets and results go",
                       description="Print the build root (FMUs, fitted parameter sets), the results directory "
                                   "and the build cache, and why (ARMCOSIM_BUILD, the checkout you are in, or "
                                   "the per-user data directory).")
    p.set_defaults(func=_cmd_where)
    p = sub.add_parser("run", help="simulate a scenario or an SSP system",
                       description="Simulate a shipped scenario or an .ssd/.ssp system with the co-simulation "
                                   "master. Missing FMUs and parameter sets are made first. Results: CSV or "
                                   "Parquet, column time, then one column per <component>.<variable>.")
    p.add_argument("system", metavar="SCENARIO|FILE.ssd|FILE.ssp",
                   help="a shipped scenario (armcosim scenarios) or a system file")
    p.add_argument("--stop-time", type=float, metavar="T", help="stop time in s (default: the system's)")
    p.add_argument("--step", type=float, metavar="H", help="base step in s (default: the system's)")
    p.add_argument("--set", action="append", metavar="C.V=VALUE",
                   help="set a parameter or input start value before the run (repeatable)")
    p.add_argument("--use", action="append", metavar="COMPONENT=FILE.fmu",
                   help="run COMPONENT with another FMU (repeatable); bindings it lacks are listed")
    p.add_argument("--out", type=OutputFile(*RESULTS, what="results"), metavar="FILE",
                   help="results file, .csv or .parquet (written while the run goes; kept if it fails)")
    p.add_argument("--algorithm", choices=["gauss-seidel", "jacobi"], default="gauss-seidel",
                   help="master algorithm: gauss-seidel (default; outputs read in feedthrough order) or "
                        "jacobi (every connection one step late, as libcosim)")
    p.add_argument("--plot", action="append", metavar="VAR[,VAR...]",
                   help="plot these variables after the run (repeatable or comma-separated; checked before "
                        "the run); variables of one unit share a panel")
    p.add_argument("--plot-out", metavar="FILE.png", type=OutputFile(*FIGURES, what="figure"),
                   help="where to save the plot (.png, .pdf or .svg; default results/plots/<system>.png)")
    p.add_argument("--timing", action="store_true",
                   help="print the time inside each component's fmi2 calls (gets, sets, doStep) per step of it "
                        "(what it includes is printed with it)")
    p.add_argument("--record-every", type=int, default=1, metavar="K",
                   help="record every K-th communication point and the last (default 1: all)")
    p.add_argument("--python", action="store_true",
                   help="step in Python instead of the compiled native loop (same results, slower; no compiler "
                        "needed)")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2, metavar="{2,3}",
                   help="FMI version of the blocks' FMUs: 3 builds (or takes from the cache) the FMI 3.0 FMUs of "
                        "the build root's blocks (fmus3/) and runs those; same schedule, same results")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: shown on a terminal once a run takes more than "
                        f"{PROGRESS_DELAY:g} s, never when stderr is a pipe or file)")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("export", help="write a scenario as a self-contained .ssp archive",
                       description="Write a scenario or system as an SSP archive with its FMUs inside and its "
                                   "parameter sets bound, for libcosim, Ecos, fmpy.ssp or any SSP tool.")
    p.add_argument("scenario", metavar="SCENARIO|FILE.ssd", help="a shipped scenario or an .ssd file")
    p.add_argument("--out", required=True, metavar="FILE.ssp", type=OutputFile(*SSP, what="SSP archive"),
                   help="the archive to write (.ssp)")
    p.add_argument("--set", action="append", metavar="C.V=VALUE", help="bake a value into the archive (repeatable)")
    p.set_defaults(func=_cmd_export)
    from .check_block import register as register_check_block

    register_check_block(sub)
    for ep in metadata.entry_points(group="armcosim.commands"):
        try:
            ep.load()(sub)
        except Exception as exc:  # noqa: BLE001 - a broken workflow must not break run
            interrupt = _interrupt_behind(exc)
            if interrupt is not None:
                raise interrupt from None
            print(f"armcosim: warning: command {ep.name!r} unavailable ({type(exc).__name__}: {exc})",
                  file=sys.stderr)
    return parser


def _stopped(exc: KeyboardInterrupt) -> int:
    """Report a run stopped by Ctrl-C or SIGTERM; the exit status (130, 143)."""
    from .signals import Terminated

    terminated = isinstance(exc, Terminated)
    print(f"armcosim: {'terminated (SIGTERM)' if terminated else 'interrupted'}", file=sys.stderr)
    return 143 if terminated else 130


def _interrupt_behind(exc: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C or SIGTERM an exception stands for, if one caused it.

    A signal arriving while a command's module is imported can surface wrapped: Python 3.11
    turns an exception raised while a class body's descriptors are set up (``__set_name__``,
    e.g. a dataclass field) into a RuntimeError caused by it. The signal must still stop the
    program, not make the command "unavailable".
    """
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def _one_line(msg: str) -> str:
    first, _, rest = msg.partition("\n")
    return first + (f" {'; '.join(line.strip() for line in rest.splitlines())}" if rest else "")


def _prepare_outputs(parser, args) -> None:
    """Check every output path a command was given, and create its output directories (announced
    on stderr), before it runs: a bad path costs nothing."""
    from .outputs import OutputPathError

    sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    chosen = sub.choices.get(args.command) if sub is not None else None
    for action in chosen._actions if chosen is not None else []:
        value = getattr(args, action.dest, None)
        if isinstance(action.type, (OutputFile, OutputDir)) and value:
            try:
                action.type.check(value, action.option_strings[0] if action.option_strings else action.dest)
            except OutputPathError as exc:
                raise OutputPathError(f"{args.command}: {exc}") from None


class _Announce(logging.Handler):
    """cosim's announcements (``armcosim`` logger, INFO and up) as ``armcosim: ...`` lines on stderr."""

    def emit(self, record):
        print(f"armcosim: {record.getMessage()}", file=sys.stderr)


def main(argv=None) -> int:
    """Entry point of the ``armcosim`` console script.

    Called as the program (``argv`` None), a run stopped by Ctrl-C or SIGTERM
    ignores further Ctrl-C while the interpreter exits: the results are on
    disk, and the exit status stays 130 (143).
    """
    code = _main(argv)
    if argv is None and code in (130, 143) and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return code


def _drop_stdout() -> None:
    """The reader of stdout went away (``| head``): send what is still buffered to /dev/null,
    so neither this command nor the interpreter's final flush prints a BrokenPipeError."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):   # stdout is not a real file (e.g. captured)
        pass


def _main(argv) -> int:
    announce = _Announce(logging.INFO)
    logger = logging.getLogger("armcosim")
    logger.addHandler(announce)
    old_level = logger.level
    logger.setLevel(logging.INFO)
    old_term = terminate_like_interrupt()
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        _prepare_outputs(parser, args)
        code = args.func(args)
    except UsageError as exc:
        print(_one_line(str(exc)), file=sys.stderr)
        return exc.exit_code
    except CosimError as exc:
        print(f"armcosim: error: {_one_line(str(exc))}", file=sys.stderr)
        return getattr(exc, "exit_code", 1)
    except BrokenPipeError:
        _drop_stdout()
        return 141
    except KeyboardInterrupt as exc:
        return _stopped(exc)
    except Exception as exc:
        interrupt = _interrupt_behind(exc)      # (a signal that surfaced wrapped, see there)
        if interrupt is None:
            raise
        return _stopped(interrupt)
    finally:
        logger.removeHandler(announce)
        logger.setLevel(old_level)
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
