"""The interop matrix: every artefact (FMU, exported SSP) x every FMI tool -> result.

Runs the interop tests (``tests/test_interop_*.py``) and builds the matrix from
their outcomes: each cell is what the tests naming it (see
``tests/interop_support.py``) found, so no cell exists without a test behind it.

Usage::

    python benchmarks/interop.py                 # print the matrix (Markdown)
    python benchmarks/interop.py --fast          # without the slow tests (VDMCheck2, fmpy rebuild)
    python benchmarks/interop.py --write-readme  # also replace the matrix in README.md
    python benchmarks/interop.py --figures       # headline figures of every scenario in every engine

Exit status 1 if any cell failed.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TESTS = sorted(str(p) for p in (ROOT / "tests").glob("test_interop_*.py"))
PROPERTY = "interop_cell"
FMU_TOOLS = ["fmpy validator", "VDMCheck2", "fmutool -check", "fmpy CS", "fmpy ME", "fmpy rebuild", "CasADi DaeBuilder", "Ecos"]
SSP_TOOLS = ["libcosim", "Ecos", "fmpy.ssp"]
#: worst first
RANK = {"FAIL": 0, "xpass": 1, "xfail": 2, "skip": 3, "ok": 4}
START, END = "<!-- interop-matrix:start -->", "<!-- interop-matrix:end -->"


class Cells:
    """pytest plugin: collects (tool, artefact) -> status and notes from the tests' user properties."""

    def __init__(self):
        self.status: dict = {}
        self.notes: dict = defaultdict(list)
        self.counts: dict = defaultdict(int)
        self.orphans: list = []   # tests that failed before naming their cell

    def pytest_runtest_logreport(self, report):
        props = [json.loads(v) for k, v in report.user_properties if k == PROPERTY]
        if report.when == "call" or (report.when == "setup" and report.outcome != "passed"):
            self.counts[_status(report)] += 1
        if not props and report.failed:
            self.orphans.append(f"{report.nodeid} ({report.when})")
        if not props or (report.when != "call" and report.outcome == "passed"):
            return
        key = (props[0]["tool"], props[0]["artefact"])
        status = _status(report)
        if key not in self.status or RANK[status] < RANK[self.status[key]]:
            self.status[key] = status
        note = props[-1]["note"] if status == "ok" else _reason(report, status)
        if note and note not in self.notes[key]:
            self.notes[key].append(note)


def _status(report) -> str:
    if hasattr(report, "wasxfail"):
        return "xpass" if report.passed else "xfail"
    return {"passed": "ok", "failed": "FAIL", "skipped": "skip"}[report.outcome]


def _reason(report, status) -> str:
    if status in ("xfail", "xpass"):
        return report.wasxfail.replace("reason: ", "")
    if status == "skip":
        return str(report.longrepr[-1]).replace("Skipped: ", "") if isinstance(report.longrepr, tuple) else ""
    lines = [ln for ln in str(report.longrepr).splitlines() if ln.startswith("E ")]
    return (lines[0][1:].strip() if lines else "failed")[:120]


def cell_text(cells: Cells, tool: str, artefact: str) -> str:
    key = (tool, artefact)
    if key not in cells.status:
        return ""
    text = "; ".join(cells.notes[key])
    status = cells.status[key]
    if status == "ok":
        return text or "ok"
    return f"**{status}**: {text}" if text else f"**{status}**"


def table(cells: Cells, tools: list[str], suffix: str) -> str:
    artefacts = sorted({a for (_, a) in cells.status if a.endswith(suffix)})
    tools = [t for t in tools if any((t, a) in cells.status for a in artefacts)]
    lines = ["| " + " | ".join([suffix.lstrip(".").upper()] + tools) + " |",
             "|" + "---|" * (len(tools) + 1)]
    for a in artefacts:
        lines.append("| " + " | ".join([f"`{a}`"] + [cell_text(cells, t, a).replace("|", "/") for t in tools]) + " |")
    return "\n".join(lines)


def matrix(cells: Cells, seconds: float, fast: bool) -> str:
    counts = ", ".join(f"{n} {k}" for k, n in sorted(cells.counts.items()))
    orphans = [f"- FAIL before naming a cell: `{o}`" for o in cells.orphans]
    return "\n".join(orphans + [
        table(cells, FMU_TOOLS, ".fmu"), "",
        table(cells, SSP_TOOLS, ".ssp"), "",
        f"Produced by `python benchmarks/interop.py{' --fast' if fast else ''}` in {seconds:.0f} s "
        f"({counts}; tests in `tests/test_interop_*.py`).",
    ])


def write_readme(text: str, readme: Path = ROOT / "README.md") -> None:
    body = readme.read_text()
    if START not in body or END not in body:
        sys.exit(f"{readme}: no {START} ... {END} markers to put the matrix between")
    body = re.sub(re.escape(START) + ".*?" + re.escape(END), lambda _: f"{START}\n{text}\n{END}", body, flags=re.S)
    readme.write_text(body)


ENGINES = ("ours, Gauss-Seidel", "ours, Jacobi", "libcosim", "Ecos", "fmpy.ssp")


def _engine_run(engine, system, ssp, step, stop):
    """``(Results or None, why it stopped)`` of one engine on one exported scenario."""
    from cosim import foreign
    from cosim.errors import CosimError
    from workflows.interop import engine_rows

    try:
        if engine.startswith("ours"):
            alg = "jacobi" if engine.endswith("Jacobi") else "gauss-seidel"
            return engine_rows(system.simulate(stop_time=stop, step=step, algorithm=alg, progress=False)), ""
        if engine == "fmpy.ssp":
            return foreign.run_fmpy_ssp(ssp, step, stop), ""
        res = foreign.run(engine.lower(), ssp, step, stop)
        return (res, "") if res.complete else (None, res.error)
    except CosimError as exc:
        return None, str(exc).splitlines()[0][:100]


def figures(step: float = 1e-3) -> str:
    """Headline figures of every shipped scenario in every engine, as a Markdown table."""
    import tempfile

    import cosim
    from workflows.interop import DETECTION, TRACKING, headline

    lines = ["| scenario | engine | " + " | ".join(TRACKING + DETECTION) + " |", "|" + "---|" * 9]
    with tempfile.TemporaryDirectory() as tmp:
        for name in sorted(cosim.scenarios()):
            system = cosim.load(name)
            ssp = system.export(Path(tmp) / f"{name}.ssp")
            stop = system.loaded.description.stop_time
            for engine in ENGINES:
                res, why = _engine_run(engine, cosim.load(ssp), ssp, step, stop)
                if res is None:
                    lines.append(f"| {name} | {engine} | stopped: {why} |" + " |" * 6)
                    continue
                h = headline(res, stop)
                cells = [f"{h[k]:.4f}" for k in TRACKING] + [f"{100 * h[k]:.1f} %" if k in h else "" for k in DETECTION]
                lines.append(f"| {name} | {engine} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fast", action="store_true", help="skip the tests marked slow")
    ap.add_argument("--write-readme", action="store_true", help="replace the matrix in README.md")
    ap.add_argument("--figures", action="store_true",
                    help="print the headline figures of every scenario in every engine instead")
    args = ap.parse_args(argv)
    if args.figures:
        print(figures())
        return 0
    cells = Cells()
    t0 = time.perf_counter()
    pytest_args = ["-q", "-p", "no:cacheprovider", "--rootdir", str(ROOT), *TESTS]
    if args.fast:
        pytest_args += ["-m", "not slow"]
    pytest.main(pytest_args, plugins=[cells])
    text = matrix(cells, time.perf_counter() - t0, args.fast)
    print("\n" + text)
    if args.write_readme:
        write_readme(text)
    return 1 if any(s in ("FAIL", "xpass") for s in cells.status.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
