"""The child process of :mod:`cosim.check_block`: runs the checks that load the FMU's binary.

``python -m cosim.check_runner --report-fd FD SLOT FILE.fmu CHECK ...``

Writes one JSON object per line to file descriptor ``FD`` (not stdout, which
the FMU may print to): ``{"begin": CHECK}`` when a check starts,
``{"at": TEXT}`` before every FMI call and scenario run (so the parent can say
where a crash happened), ``{"result": {"name", "status", "message"}}`` when a
check ends. The checks run in the order given; ``determinism`` repeats the
behavioural run (made here or by the ``behaviour`` check before it) and
compares the two bit for bit.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback

import numpy as np


class Reporter:
    def __init__(self, fd: int):
        self.out = os.fdopen(fd, "w", buffering=1)

    def send(self, **obj):
        self.out.write(json.dumps(obj) + "\n")
        self.out.flush()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cosim.check_runner")
    parser.add_argument("--report-fd", type=int, required=True)
    parser.add_argument("slot")
    parser.add_argument("fmu")
    parser.add_argument("checks", nargs="+")
    args = parser.parse_args(argv)
    rep = Reporter(args.report_fd)

    from . import behaviour, fmi_probe
    from .contracts import slot
    from .fmu_file import read_fmu

    contract = slot(args.slot)
    md, unpacked = read_fmu(args.fmu)
    mark = lambda text: rep.send(at=text)  # noqa: E731
    binary = None
    first_run = None
    for name in args.checks:
        rep.send(begin=name)
        try:
            if name in fmi_probe.PROBES:
                if binary is None:
                    mark("loading the binary (dlopen)")
                    binary = fmi_probe.binary(unpacked, md, mark)
                status, message = fmi_probe.PROBES[name](binary, contract)
                message = binary.say(message)
            elif name == "behaviour":
                mark("behavioural run")
                out = behaviour.run(args.slot, args.fmu, contract)
                first_run = out
                status, message = out.status, out.message
            elif name == "determinism":
                if first_run is None:
                    mark("behavioural run (first)")
                    first_run = behaviour.run(args.slot, args.fmu, contract)
                if not first_run.data:
                    status, message = "skip", "the behavioural run did not finish"
                else:
                    mark("behavioural run (second)")
                    again = behaviour.run(args.slot, args.fmu, contract)
                    status, message = _compare(first_run.data, again.data)
            else:
                status, message = "fail", f"unknown check {name!r}"
        except fmi_probe.ProbeError as exc:
            status, message = "fail", binary.say(str(exc)) if binary is not None else str(exc)
        except Exception as exc:  # noqa: BLE001 - a verdict, never a traceback
            tb = traceback.extract_tb(exc.__traceback__)[-1]
            status, message = "fail", f"{type(exc).__name__}: {exc} (at {os.path.basename(tb.filename)}:{tb.lineno})"
        rep.send(result={"name": name, "status": status, "message": message})
    return 0


def _compare(a, b) -> tuple[str, str]:
    if len(a) != len(b) or any(x.shape != y.shape for x, y in zip(a, b)):
        return "fail", "the two runs recorded different shapes"
    for x, y in zip(a, b):
        same = np.array_equal(x.view(np.uint64), y.view(np.uint64))
        if not same:
            diff = np.nanmax(np.abs(x - y))
            rows = np.nonzero(np.any(x.view(np.uint64) != y.view(np.uint64), axis=1))[0]
            return "fail", (f"two identical runs differ (first at t={x[rows[0], 0]:.6g}, by up to {diff:.3g}): "
                            "the FMU is not deterministic (global state, uninitialised memory, wall-clock seed?)")
    n = sum(x.shape[0] for x in a)
    return "pass", f"two runs bit-identical ({n} rows x {a[0].shape[1] - 1} columns compared)"


if __name__ == "__main__":
    sys.exit(main())
