"""``armcosim`` command line (also ``python -m cosim``): a thin layer over :mod:`cosim.api`.

Own subcommands: ``scenarios``, ``run`` (``--use C=FILE.fmu`` swaps a
component), ``export``, ``check-block`` (:mod:`cosim.check_block`). Others are discovered
from the entry-point group ``armcosim.commands``: each entry point is a
``register(subparsers)`` function; one that fails to import is skipped with a
warning on stderr, so a broken workflow never breaks ``run``.

User errors (:class:`cosim.errors.CosimError`) print one line on stderr and
exit 1; Ctrl-C flushes the partial results (with ``--out``) and exits 130.
"""

from __future__ import annotations

import argparse
import sys
from importlib import metadata

from .errors import CosimError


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


def _cmd_run(args) -> int:
    from . import api
    from .execution import Interrupted
    from .observers import timing_table

    system = api.load(args.system)
    for text in args.use or []:
        _use(system, text)
    for text in args.set or []:
        target, value = _parse_set(system, text)
        system.set(target, value)
    print(f"{args.system}: running ({args.algorithm}"
          f"{', python loop' if args.python else ''})", file=sys.stderr, flush=True)
    try:
        res = system.simulate(stop_time=args.stop_time, step=args.step, algorithm=args.algorithm,
                              out=args.out, progress=args.progress, native=not args.python)
    except Interrupted as exc:
        n = len(exc.partial)
        where = f"; {n} rows written to {args.out}" if args.out else ""
        print(f"armcosim: interrupted at t={exc.partial.time[-1] if n else 0:g}{where}", file=sys.stderr)
        return 130
    print(f"{args.system}: {len(res)} rows x {len(res.columns)} columns, t = {res.time[0]:g} .. "
          f"{res.time[-1]:g} s ({res.meta['algorithm']})" + (f" -> {args.out}" if args.out else ""),
          file=sys.stderr)
    if args.timing:
        print(timing_table(res.timing), file=sys.stderr)
    if args.plot:
        from .plot import plot_results

        out = args.plot_out or "plot.png"
        plot_results(res, args.plot, out)
        print(f"plot -> {out}", file=sys.stderr)
    return 0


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
    parser = argparse.ArgumentParser(prog="armcosim", description="Robot motion control under sensor "
                                     "failure, co-simulated as FMI components.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser("run", help="simulate a scenario or an SSP system")
    p.add_argument("system", metavar="SCENARIO|FILE.ssd|FILE.ssp")
    p.add_argument("--stop-time", type=float, help="stop time in s (default: the system's)")
    p.add_argument("--step", type=float, help="base step in s (default: the system's)")
    p.add_argument("--set", action="append", metavar="C.V=VALUE", help="set a parameter or input start value")
    p.add_argument("--use", action="append", metavar="COMPONENT=FILE.fmu",
                   help="run COMPONENT with another FMU (repeatable); bindings it lacks are listed")
    p.add_argument("--out", help="results file (.csv, or .parquet)")
    p.add_argument("--algorithm", choices=["gauss-seidel", "jacobi"], default="gauss-seidel")
    p.add_argument("--plot", nargs="+", metavar="VAR", help="plot these recorded variables")
    p.add_argument("--plot-out", metavar="FILE.png", help="where to save the plot (default plot.png)")
    p.add_argument("--timing", action="store_true", help="print per-component doStep timing")
    p.add_argument("--python", action="store_true", help="use the pure-Python step loop")
    p.add_argument("--progress", action="store_true", default=None, help="show a progress bar")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("export", help="write a scenario as a self-contained .ssp archive")
    p.add_argument("scenario")
    p.add_argument("--out", required=True, metavar="FILE.ssp")
    p.add_argument("--set", action="append", metavar="C.V=VALUE", help="bake a value into the archive")
    p.set_defaults(func=_cmd_export)
    from .check_block import register as register_check_block

    register_check_block(sub)
    for ep in metadata.entry_points(group="armcosim.commands"):
        try:
            ep.load()(sub)
        except Exception as exc:  # noqa: BLE001 - a broken workflow must not break run
            print(f"armcosim: warning: command {ep.name!r} unavailable ({type(exc).__name__}: {exc})",
                  file=sys.stderr)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``armcosim`` console script."""
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        code = args.func(args)
    except CosimError as exc:
        msg = str(exc)
        first, _, rest = msg.partition("\n")
        print(f"armcosim: error: {first}" + (f" {'; '.join(l.strip() for l in rest.splitlines())}" if rest else ""),
              file=sys.stderr)
        return getattr(exc, "exit_code", 1)
    except KeyboardInterrupt:
        print("armcosim: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
