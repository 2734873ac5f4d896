"""``armcosim campaign``: the command line of :func:`workflows.campaign.run.run_campaign`."""
from __future__ import annotations

import sys
from pathlib import Path

from cosim.locations import results_dir
from cosim.outputs import OutputDir
from workflows.campaign.grid import (ALGORITHMS, DETECTORS, DURATION, KINDS, LAP, ONSETS, SIZES, SKIP,
                                     CampaignError, Grid, parse_list, parse_pairs)
from workflows.campaign.run import run_campaign


def register(subparsers) -> None:
    """Add ``campaign`` (see :mod:`workflows.campaign` and ``armcosim campaign --help``)."""
    p = subparsers.add_parser(
        "campaign", help="Monte Carlo FDI evaluation over detectors x master algorithms x fault onsets x "
                         "faults (channel x kind x size, and pairs of channels) x seeds, on Dask",
        description="One run per grid point: the detector's scenario (fdi_pca: fdi_paper, fdi_model: "
                    "fdi_model) with the fault in slot 1 (and 2, for a pair) of the sensors block from "
                    "--t-on for --duration s, sizes in units of the channel's noise std, under each master "
                    "algorithm. Writes OUT/campaign.parquet (one row per run), OUT/samples.parquet "
                    "(per-sample T for the ROC sweep), OUT/summary.{csv,md}, OUT/floor.json (the "
                    "detectability floor), OUT/drift_floor.json (with drifts in the grid: the earliest "
                    "detection any test could make) and OUT/figures/*.png. Finished runs are kept in OUT/runs/: rerun "
                    "the same command to resume an interrupted campaign. Metrics: docs/FDI.md.")
    p.add_argument("--seeds", type=int, default=5, help="noise seeds 1..N per grid point (default 5)")
    p.add_argument("--sensors", default="1,2,3,4,5,6",
                   help="faulty channels of the single faults (default 1,2,3,4,5,6; 'none': no single faults)")
    p.add_argument("--kinds", default=",".join(KINDS), help=f"fault kinds (default {','.join(KINDS)})")
    p.add_argument("--sizes", default=",".join(f"{s:g}" for s in SIZES),
                   help="fault sizes in units of the channel's noise std (default "
                        f"{','.join(f'{s:g}' for s in SIZES)})")
    p.add_argument("--pairs", default="all",
                   help="channel pairs faulty at once: 'all' (default, the 15 pairs), 'none', or e.g. 2+4,1+6")
    p.add_argument("--pair-kinds", default="bias", help="fault kinds of the pairs (default bias)")
    p.add_argument("--pair-sizes", default="10", help="fault sizes of the pairs, noise stds (default 10)")
    p.add_argument("--detectors", default=",".join(DETECTORS),
                   help=f"detectors (default {','.join(DETECTORS)})")
    p.add_argument("--algorithms", default=",".join(ALGORITHMS),
                   help=f"master algorithms (default {','.join(ALGORITHMS)})")
    p.add_argument("--stop-time", type=float, default=LAP, help=f"run length, s (default {LAP})")
    p.add_argument("--t-on", default=",".join(f"{t:g}" for t in ONSETS),
                   help="fault onsets, s; one before --skip is a fault during start-up (default "
                        f"{','.join(f'{t:g}' for t in ONSETS)})")
    p.add_argument("--duration", type=float, default=DURATION,
                   help=f"how long each fault lasts, s; 0: to the end of the run (default {DURATION:g})")
    p.add_argument("--skip", type=float, default=SKIP,
                   help=f"end of the start-up window, reported apart, s (default {SKIP})")
    p.add_argument("--set", action="append", default=[], metavar="COMPONENT.VARIABLE=VALUE",
                   help="set a value in every run (repeatable)")
    p.add_argument("--params", action="append", default=[], metavar="DETECTOR=FILE.ssv",
                   help="another parameter set for a detector's fdi component, e.g. "
                        "fdi_pca=build/params/fdi_pca_empirical.ssv (repeatable)")
    p.add_argument("--out", default=str(results_dir("campaign")), type=OutputDir(),
                   help="output directory (default: %(default)s; see armcosim where)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="address of an existing Dask scheduler (default: start a local cluster)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of the local cluster (default: the number of cores; "
                        "ignored with --scheduler)")
    p.add_argument("--serial", action="store_true", help="run in this process without Dask (debugging)")
    p.add_argument("--chunk", type=int, default=None, help="runs per Dask task (default: automatic)")
    p.add_argument("--far", type=float, default=0.01,
                   help="false-alarm rate of the fixed-FAR detection figures (default 0.01)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.set_defaults(func=_main)


def grid_from_args(args) -> Grid:
    """The :class:`Grid` of parsed CLI options."""
    if args.seeds < 1:
        raise CampaignError(f"campaign: --seeds {args.seeds} must be a positive integer")
    sets = []
    for text in args.set:
        target, sep, value = text.partition("=")
        if not sep or not target.strip():
            raise CampaignError(f"campaign: --set {text!r}: expected COMPONENT.VARIABLE=VALUE")
        sets.append((target.strip(), value.strip()))
    sensors = [] if args.sensors.strip().lower() == "none" else parse_list(args.sensors, int, "--sensors")
    return Grid(seeds=range(1, args.seeds + 1), sensors=sensors,
                kinds=parse_list(args.kinds, str, "--kinds"), sizes=parse_list(args.sizes, float, "--sizes"),
                pairs=parse_pairs(args.pairs), pair_kinds=parse_list(args.pair_kinds, str, "--pair-kinds"),
                pair_sizes=parse_list(args.pair_sizes, float, "--pair-sizes"),
                detectors=parse_list(args.detectors, str, "--detectors"),
                algorithms=parse_list(args.algorithms, str, "--algorithms"), stop_time=args.stop_time,
                onsets=parse_list(args.t_on, float, "--t-on"), duration=args.duration or None,
                skip=args.skip, sets=sets)


def _main(args) -> int:
    grid = grid_from_args(args)
    params = {}
    for text in args.params:
        det, sep, path = text.partition("=")
        if not sep or not det.strip() or not path.strip():
            raise CampaignError(f"campaign: --params {text!r}: expected DETECTOR=FILE.ssv")
        params[det.strip()] = path.strip()
    try:
        run_campaign(grid, args.out, scheduler=args.scheduler, workers=args.workers, serial=args.serial,
                     chunk=args.chunk, figures=not args.no_figures, far=args.far, params=params)
    except KeyboardInterrupt:
        print(f"armcosim: campaign interrupted; finished runs are stored in {Path(args.out) / 'runs'}: "
              "run the same command again to continue", file=sys.stderr)
        return 130
    return 0
