"""``armcosim check-block SLOT FILE.fmu``: hold any FMU to a slot's contract.

The checks, in order (``CHECKS``); each ends ``pass``, ``warn``, ``fail`` or
``skip`` with a reason, and the verdict is *pass* only if none fails:

==============  =========================================================  =======
check           what                                                       where
==============  =========================================================  =======
archive         the file unpacks, modelDescription.xml parses as FMI 2.0   here
                or 3.0 co-simulation, a binary for this platform is there
validator       fmpy's validator; its findings are warnings (the contract  here
                checks what matters to the slot itself)
ports           the slot's ports (:mod:`cosim.contracts`): present,        here
                causality, type; a differing unit fails, a missing one
                warns
parameters      the parameters the shipped scenarios bind (missing: warn)  here
host            ``needsExecutionTool`` (pythonfmu): what an importer needs here
call-sequence   instantiate, setup, init, steps, terminate, reset, again   child
illegal-calls   calls FMI forbids in that state are refused, no crash      child
state           Get/SetFMUstate round trip, where claimed                  child
behaviour       the FMU in its slot of a shipped scenario, run by our      child
                master (:mod:`cosim.behaviour`; tolerances in the
                contract)
determinism     the behavioural run twice: bit-identical                   child
==============  =========================================================  =======

Checks marked *child* load the FMU's binary; they run in a child process
(:mod:`cosim.check_runner`), so an FMU that crashes (a signal, an abort) or
hangs gives a *fail* naming the call it died in, and the remaining checks go
on in a fresh child. The illegal calls always get a child of their own (an FMU
may be left in a bad state by them).

The same checks are test items under pytest (:mod:`cosim.pytest_plugin`).
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from .contracts import SLOT_NAMES, check_ports, fold_names, slot
from .errors import CosimError

STATIC = ("archive", "validator", "ports", "parameters", "host")
DYNAMIC = ("call-sequence", "illegal-calls", "state", "behaviour", "determinism")
CHECKS = STATIC + DYNAMIC
#: seconds a child may take for one check before it is called hung and killed
CHECK_TIMEOUT = 120.0


class ContractError(CosimError, AssertionError):
    """An FMU failed a required check of its slot's contract (:meth:`Report.check`)."""


@dataclass
class CheckResult:
    name: str
    status: str      # pass, warn, fail, skip
    message: str


@dataclass
class Report:
    """The outcome of :func:`check_block`."""

    slot: str
    fmu: Path
    results: list[CheckResult] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """True if no check failed (warnings and skips do not fail the contract)."""
        return not any(r.status == "fail" for r in self.results)

    def check(self) -> "Report":
        """Raise :class:`ContractError` listing every failed check (returns the report if none failed)."""
        failed = [r for r in self.results if r.status == "fail"]
        if failed:
            raise ContractError(f"{self.fmu} does not fill the {self.slot} slot: "
                                + "; ".join(f"{r.name}: {r.message}" for r in failed))
        return self

    def result(self, name: str) -> CheckResult:
        return next(r for r in self.results if r.name == name)

    def format(self) -> str:
        """The readable report: one line per check, then the verdict."""
        width = max(len(n) for n in CHECKS)
        lines = [f"check-block {self.slot} {self.fmu}"]
        for r in self.results:
            lines.append(f"  {r.status.upper():<4}  {r.name:<{width}}  {r.message}")
        counts = {s: sum(r.status == s for r in self.results) for s in ("pass", "warn", "fail", "skip")}
        lines.append(f"verdict: {'PASS' if self.ok else 'FAIL'} ({counts['pass']} passed, {counts['warn']} "
                     f"warnings, {counts['fail']} failed, {counts['skip']} skipped) in {self.seconds:.1f} s")
        return "\n".join(lines)


def check_block(slot_name: str, fmu, *, timeout: float = CHECK_TIMEOUT) -> Report:
    """Run every check of slot ``slot_name``'s contract on ``fmu``.

    Parameters
    ----------
    slot_name : {"trajectory", "controller", "plant", "sensors", "fdi"}
    fmu : str or os.PathLike
    timeout : float
        Seconds one child-side check may take before the FMU is called hung.

    Returns
    -------
    Report
        ``report.ok`` is the verdict; ``report.format()`` the readable report.

    Raises
    ------
    cosim.errors.BadFileError
        Unknown slot; cosim.errors.MissingFileError if ``fmu`` does not exist.
    """
    from .errors import MissingFileError

    contract = slot(slot_name)
    path = Path(fmu)
    if not path.is_file():
        raise MissingFileError(f"{path}: FMU not found")
    t0 = time.perf_counter()
    report = Report(slot_name, path)
    md = _static(report, contract, path)
    if md is not None:
        ports_ok = report.result("ports").status != "fail"
        todo = [n for n in DYNAMIC if ports_ok or n not in ("behaviour", "determinism")]
        # the illegal calls get a process of their own: an FMU they leave broken (pythonfmu leaves a
        # Python exception set after a refused call) must not spoil the checks after them
        results = []
        for group in ([n for n in todo if n != "illegal-calls"], ["illegal-calls"]):
            results += _run_children(slot_name, path, group, timeout)
        order = {n: i for i, n in enumerate(CHECKS)}
        report.results += sorted(results, key=lambda r: order[r.name])
        if not ports_ok:
            report.results += [CheckResult(n, "skip", "the ports do not fill the slot")
                               for n in ("behaviour", "determinism")]
    else:
        report.results += [CheckResult(n, "skip", "the archive cannot be opened") for n in CHECKS[1:]]
    report.seconds = time.perf_counter() - t0
    return report


# ---------------------------------------------------------------- static checks (this process)
def _static(report: Report, contract, path: Path):
    from .fmu_file import read_fmu

    add = lambda *a: report.results.append(CheckResult(*a))  # noqa: E731
    try:
        md, unpacked = read_fmu(path)
    except CosimError as exc:
        add("archive", "fail", str(exc))
        return None
    add("archive", "pass", f"FMI {md.fmi_version} co-simulation, model {md.model_name!r}, "
                           f"{len(md.variables)} variables, binary for this platform present")
    add("validator", *_validator(path))
    findings = check_ports(contract, md)
    errors = [f.message for f in findings if f.level == "error"]
    warns = [f.message for f in findings if f.level == "warning"]
    present = [p.name for p in contract.ports if p.name in md.by_name]
    optional = [p.name for p in contract.ports if not p.required and p.name in md.by_name]
    if errors:
        add("ports", "fail", "; ".join(errors) + (f" (also: {_fold_warnings(warns)})" if warns else ""))
    elif warns:
        add("ports", "warn", f"{len(present)} slot ports present; {_fold_warnings(warns)}")
    else:
        add("ports", "pass", f"{len(present)} slot ports present with the slot's causality, type and unit"
                             + (f" (optional: {', '.join(fold_names(optional))})" if optional else ""))
    add("parameters", *_parameters(contract, md))
    add("host", *_host(path))
    return md


def _fold_warnings(warns) -> str:
    no_unit = [w.split("'")[1] for w in warns if "declares no unit" in w]
    other = [w for w in warns if "declares no unit" not in w]
    parts = [f"no unit declared on {', '.join(fold_names(no_unit))}"] if no_unit else []
    return "; ".join(parts + other)


def _validator(path: Path):
    try:
        from fmpy.validation import validate_fmu
    except ImportError:  # pragma: no cover - fmpy is a dependency
        return "skip", "fmpy's validator is not installed"
    try:
        problems = validate_fmu(str(path))
    except Exception as exc:  # noqa: BLE001 - the validator's own failure is a finding
        return "warn", f"fmpy's validator failed: {type(exc).__name__}: {exc}"
    if not problems:
        return "pass", "fmpy's validator finds nothing"
    shown = "; ".join(p.strip().replace("\n", " ") for p in problems[:3])
    more = f" (+{len(problems) - 3} more)" if len(problems) > 3 else ""
    return "warn", f"fmpy's validator: {len(problems)} finding{'s' if len(problems) > 1 else ''}: {shown}{more}"


def _parameters(contract, md):
    missing, bad = {}, []
    for p in contract.parameters:
        v = md.by_name.get(p.name)
        if v is None:
            if p.bound_by:
                missing.setdefault(p.bound_by, []).append(p.name)
        elif v.causality != "parameter" or v.type != p.type:
            bad.append(f"{p.name} is {v.causality} {v.type} (the slot's is a {p.type} parameter)")
    if not missing and not bad:
        return "pass", "has every parameter the shipped scenarios bind"
    parts = [f"{', '.join(fold_names(names))} (bound by {', '.join(scen)})" for scen, names in missing.items()]
    text = ("not bound where missing, the FMU keeps its own values: " + "; ".join(parts)) if parts else ""
    return "warn", "; ".join(x for x in (text, *bad) if x)


def _host(path: Path):
    import xml.etree.ElementTree as ET
    import zipfile

    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    cs = root.find("CoSimulation")
    tool = root.get("generationTool", "")
    if cs is None or cs.get("needsExecutionTool") != "true":
        return "pass", "self-contained binary (needsExecutionTool is not set)"
    if tool.lower().startswith("pythonfmu"):
        return "warn", (f"needsExecutionTool=\"true\" ({tool}): the binary runs the model's Python inside the "
                        "importing process, so it needs a Python 3 interpreter there; our master and the check's "
                        "child are Python processes and host it (the FMU brings its own pythonfmu package; "
                        "packages the model imports must be installed); a C/C++ importer such as libcosim "
                        "needs LD_PRELOAD=libpython3.X.so")
    return "warn", "needsExecutionTool=\"true\": the FMU needs an external tool in the importing process"


# ---------------------------------------------------------------- child-side checks
def _run_children(slot_name: str, path: Path, todo: list[str], timeout: float) -> list[CheckResult]:
    results: list[CheckResult] = []
    while todo:
        got, crashed = _one_child(slot_name, path, todo, timeout)
        results += got
        done = {r.name for r in got}
        todo = [n for n in todo if n not in done]
        if crashed is not None:
            results.append(crashed)
            todo = [n for n in todo if n != crashed.name]
            if crashed.name == "behaviour" and "determinism" in todo:
                todo.remove("determinism")
                results.append(CheckResult("determinism", "skip", "the behavioural run crashed"))
    return results


def _one_child(slot_name, path, todo, timeout):
    """Run ``todo`` in one child; returns (results, crash result or None)."""
    r, w = os.pipe()
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen([sys.executable, "-m", "cosim.check_runner", "--report-fd", str(w), slot_name,
                                 str(path.resolve()), *todo], pass_fds=(w,), stdin=subprocess.DEVNULL,
                                stdout=log, stderr=log)
        os.close(w)
        results, current, at = [], None, "starting the child"
        buf = b""
        deadline = time.monotonic() + timeout
        hung = False
        with os.fdopen(r, "rb") as pipe:
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    hung = True
                    proc.kill()
                    break
                ready, _, _ = select.select([pipe], [], [], left)
                if not ready:
                    continue
                chunk = os.read(pipe.fileno(), 65536)
                if not chunk:
                    break
                buf += chunk
                *lines, buf = buf.split(b"\n")
                for line in lines:
                    msg = json.loads(line)
                    if "begin" in msg:
                        current, at = msg["begin"], "the start of the check"
                        deadline = time.monotonic() + timeout
                    elif "at" in msg:
                        at = msg["at"]
                    elif "result" in msg:
                        results.append(CheckResult(**msg["result"]))
                        current = None
        code = proc.wait()
        log.seek(0)
        tail = [ln for ln in log.read().decode(errors="replace").splitlines() if ln.strip()][-3:]
    if current is None and code == 0:
        return results, None
    name = current if current is not None else todo[min(len(results), len(todo) - 1)]
    if hung:
        why = f"did not finish within {timeout:g} s (hung?) in {at}; killed"
    elif code < 0:
        why = f"the FMU crashed the process ({_signal_name(-code)}) in {at}"
    else:
        why = f"the check's process exited with code {code} in {at}"
    if tail:
        why += f"; last output: {' | '.join(tail)}"
    return results, CheckResult(name, "fail", why)


def _signal_name(sig: int) -> str:
    try:
        return signal.Signals(sig).name
    except ValueError:
        return f"signal {sig}"


# ---------------------------------------------------------------- CLI
def cli(args) -> int:
    """``armcosim check-block``: print the report, exit 0 only if every required check passes."""
    if not args.timeout > 0:
        raise CosimError(f"--timeout {args.timeout:g}: must be a positive number of seconds")
    report = check_block(args.slot, args.fmu, timeout=args.timeout)
    print(report.format())
    return 0 if report.ok else 1


def register(sub) -> None:
    """Add ``check-block`` to the ``armcosim`` subcommands."""
    p = sub.add_parser("check-block", help="hold an FMU to a slot's contract (pass/fail/warning per check)",
                       description="Run the contract of SLOT on FILE.fmu and print a report; exit 0 only if "
                                   "every required check passes (warnings do not fail).")
    p.add_argument("slot", choices=SLOT_NAMES, metavar="SLOT", help=f"one of {', '.join(SLOT_NAMES)}")
    p.add_argument("fmu", metavar="FILE.fmu", help="the FMI 2.0 or 3.0 co-simulation FMU to check")
    p.add_argument("--timeout", type=float, default=CHECK_TIMEOUT,
                   help=f"seconds one check may take before the FMU is called hung (default {CHECK_TIMEOUT:g})")
    p.set_defaults(func=cli)


__all__ = ["check_block", "Report", "CheckResult", "CHECKS", "ContractError", "register"]
