"""``armcosim build`` and ``armcosim validate``."""
from __future__ import annotations

import sys
from pathlib import Path

from cosim.outputs import OutputDir, ensure_dir
from workflows.errors import BuildError


def register_build(subparsers) -> None:
    """Add ``build [--out DIR] [BLOCK ...]``."""
    from models.registry import block_names
    p = subparsers.add_parser(
        "build", help="generate, compile and package FMUs (default: all blocks)",
        description="Generate each block's C code from its CasADi model, compile it with the system C compiler "
                    "and package the FMU (FMI 2.0, or FMI 3.0 with --fmi 3; co-simulation and, for continuous "
                    "blocks, model exchange). Builds are reproducible and cached by content ($ARMCOSIM_CACHE): "
                    "an unchanged block is a cache hit. Default output: the build root's fmus/ (fmus3/ for "
                    "FMI 3; armcosim where).")
    p.add_argument("blocks", nargs="*", metavar="BLOCK",
                   help=f"block names (default: all of {', '.join(block_names())})")
    p.add_argument("--out", default=None, type=OutputDir(), metavar="DIR",
                   help="output directory (default: the build root's fmus/, or fmus3/ with --fmi 3; see "
                        "armcosim where)")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2, metavar="{2,3}",
                   help="FMI version of the FMUs: 2 (FMI 2.0, default) or 3 (FMI 3.0: the same variables, "
                        "adjoint derivatives, event mode for the sampled blocks)")
    p.add_argument("--no-cache", action="store_true", help="rebuild even if an identical build is cached")
    p.set_defaults(func=run_build)


def register_validate(subparsers) -> None:
    """Add ``validate FMU ...``."""
    p = subparsers.add_parser(
        "validate", help="check FMUs (fmpy validator, archive, binary); exit 1 on problems",
        description="Check each FMU: archive layout and sizes, modelDescription.xml with fmpy's validator, "
                    "and the binary of every declared interface (ELF headers, the fmi2 or fmi3 functions). Prints "
                    "'ok' per clean FMU and every problem otherwise; exit 1 if any FMU has a problem.")
    p.add_argument("fmus", nargs="+", metavar="FMU", help="the .fmu files to check (any FMI 2.0 or 3.0 FMU)")
    p.set_defaults(func=run_validate)


def run_build(args) -> int:
    """Build the named blocks (a :class:`workflows.errors.BuildError` for a user mistake)."""
    from fmu.build import CacheError, build
    from fmu.compiler import CompileError, CompilerNotFoundError
    from models.registry import block_names, make_block
    from workflows.artifacts import fmu_dir_of
    names = args.blocks or block_names()
    unknown = [n for n in names if n not in block_names()]
    if unknown:
        raise BuildError(f"unknown block {', '.join(unknown)}; known blocks: {', '.join(block_names())}")
    out = ensure_dir(Path(args.out) if args.out else fmu_dir_of(args.fmi))
    for name in names:
        try:
            report = build(make_block(name), out, use_cache=not args.no_cache, fmi_version=args.fmi)
        except CompilerNotFoundError as err:
            raise BuildError(str(err)) from None
        except (CompileError, CacheError) as err:
            raise BuildError(f"building {name}: {err}") from None
        size = report.path.stat().st_size / 1024
        how = "cache hit" if report.cached else "built"
        print(f"{report.path}  {size:.0f} KiB  {how} in {report.seconds:.2f} s  guid {report.guid}")
    return 0


def run_validate(args) -> int:
    from fmu.validate import validate
    bad = 0
    for path in args.fmus:
        problems = validate(path)
        if problems:
            bad += 1
            for p in problems:
                print(p, file=sys.stderr)
        else:
            print(f"{path}: ok")
    return 1 if bad else 0
