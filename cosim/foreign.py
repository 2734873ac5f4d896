"""Run an SSP archive in another FMI engine (libcosim, Ecos) and get :class:`Results` back.

Each engine runs in a child process (``python -m cosim.libcosim_run`` or
``python -m cosim.ecos_run``): both can take the process down on some inputs
(libcosim segfaults on a slave whose ``fmi2Instantiate`` returns NULL), and a
crash must not take the caller with it. The child writes an ``.npz`` file
(:func:`save_run`); :func:`run` turns it into a :class:`cosim.observers.Results`.

What a run holds
----------------
* One row per base step *after* initialization, at ``t = h, 2h, ..., n h``:
  neither engine offers a row at the start time before its first step. The
  row at ``t`` holds every output after the step that reached ``t``.
* One column ``component.variable`` per output (Real, Integer, Boolean) of
  every component.
* ``complete`` is False when the engine stopped early (libcosim returns from a
  failed step) or, for Ecos, which ignores ``fmi2DoStep``'s status and goes on,
  at the first non-finite output; ``error`` says why and the rows up to that
  point are kept, like the master's ``.partial``.

Usage from the command line (children), for a base step of ``STEP_NS``
nanoseconds and ``N_STEPS`` steps::

    python -m cosim.libcosim_run SYSTEM.ssp STEP_NS N_STEPS OUT.npz [--no-record]
    python -m cosim.ecos_run SYSTEM.ssp STEP_NS N_STEPS OUT.npz [--no-record]
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from .errors import CosimError, MissingFileError
from .observers import Results

#: Engine name -> module whose ``main`` runs an SSP in it (as a child process).
ENGINES = {"libcosim": "cosim.libcosim_run", "ecos": "cosim.ecos_run"}
#: Output types recorded.
RECORDED_TYPES = ("Real", "Integer", "Boolean")


class EngineError(CosimError, RuntimeError):
    """A foreign engine is missing, crashed, or did not finish in time."""


def run(engine: str, ssp, step: float, stop_time: float, *, timeout: float = 600.0) -> Results:
    """Run ``ssp`` in ``engine`` from 0 to ``stop_time`` with base step ``step``.

    Parameters
    ----------
    engine : {"libcosim", "ecos"}
    ssp : str or os.PathLike
        An ``.ssp`` archive (libcosim also takes an unpacked directory).
    step : float
        Base step (s); components step at their ``osp:StepSizeHint``.
    stop_time : float
        End of the run (s); ``round(stop_time / step)`` steps are taken.
    timeout : float
        Seconds before the child is killed.

    Returns
    -------
    Results
        See the module docstring; ``complete`` is False when the engine stopped early.

    Raises
    ------
    EngineError
        Unknown engine, engine not installed, child crashed or timed out.
    MissingFileError
        No such archive.
    """
    if engine not in ENGINES:
        raise EngineError(f"unknown engine {engine!r}; known: {', '.join(ENGINES)}")
    if not Path(ssp).exists():
        raise MissingFileError(f"{ssp}: SSP archive not found")
    h_ns = round(step * 1e9)
    n = round(stop_time / step)
    with tempfile.TemporaryDirectory(prefix=f"armcosim-{engine}-") as tmp:
        out = Path(tmp) / "run.npz"
        cmd = [sys.executable, "-m", ENGINES[engine], str(ssp), str(h_ns), str(n), str(out)]
        try:
            # Ecos unpacks the archive under the temporary directory and leaves it there.
            env = {**os.environ, "TMPDIR": tmp}
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
        except subprocess.TimeoutExpired:
            raise EngineError(f"{engine} did not finish {ssp} within {timeout:g} s") from None
        if proc.returncode != 0 or not out.is_file():
            raise EngineError(f"{engine} failed on {ssp} ({_exit_reason(proc.returncode)}): "
                              f"{_tail(proc.stderr)}")
        return load_run(out)


def _exit_reason(code: int) -> str:
    if code < 0:
        try:
            return f"crashed with {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _tail(text: str, lines: int = 6) -> str:
    kept = [ln for ln in (text or "").strip().splitlines() if ln.strip()]
    return " | ".join(kept[-lines:]) or "(no output)"


# ---------------------------------------------------------------- the file between child and parent


def save_run(path, time, rows, columns, types, *, complete=True, error="", wall=0.0) -> None:
    """Write a run (child side); see :func:`load_run`."""
    data = np.asarray(rows, dtype=np.float64).reshape(len(time), len(columns))
    np.savez(path, time=np.asarray(time, dtype=np.float64), data=data,
             columns=np.asarray(columns, dtype=str), types=np.asarray(types, dtype=str),
             complete=np.array(bool(complete)), error=np.array(str(error or "")), wall=np.array(float(wall)))


def load_run(path) -> Results:
    """Read a run written by :func:`save_run` (``meta["wall"]``: engine time in s)."""
    with np.load(path) as f:
        error = str(f["error"]) or None
        return Results(f["time"], f["data"], [str(c) for c in f["columns"]], [str(t) for t in f["types"]],
                       complete=bool(f["complete"]), error=error, meta={"wall": float(f["wall"])})


def parse_args(argv, usage: str):
    """``(system, h_ns, n, out, record)`` from a child's command line."""
    args = [a for a in argv if a != "--no-record"]
    if len(args) != 4:
        sys.exit(f"usage: {usage}")
    return args[0], int(args[1]), int(args[2]), args[3], "--no-record" not in argv


class RowRecorder:
    """The rows a child records; :meth:`add` says when a row holds a non-finite value."""

    def __init__(self, columns):
        self.columns = list(columns)
        self.times: list = []
        self.rows: list = []

    def add(self, t: float, row) -> str | None:
        """Keep the row at ``t``; return ``"<column> is not finite at t = ..."`` if one is, else None."""
        self.times.append(t)
        self.rows.append(row)
        bad = np.flatnonzero(~np.isfinite(np.asarray(row, dtype=float)))
        return f"{self.columns[bad[0]]} is not finite at t = {t:.9g} s" if bad.size else None



def flat_parameters(ssp) -> dict:
    """An archive's parameter bindings as ``{"component.variable": value}``.

    For tools that run our archives but do not apply their bindings (fmpy.ssp
    takes them as ``simulate_ssp(..., parameter_set=...)``, see docs/INTEROP.md).
    Later bindings of a component win, as in :mod:`cosim.ssp`.
    """
    from .ssp import read_ssp

    return {f"{comp.name}.{name}": value for comp in read_ssp(ssp).components
            for b in comp.bindings for name, value in (b.values or {}).items()}


def run_fmpy_ssp(ssp, step: float, stop_time: float, *, bindings: bool = True) -> Results:
    """Run ``ssp`` with ``fmpy.ssp.simulate_ssp`` in this process, as docs/INTEROP.md shows.

    fmpy.ssp applies no parameter bindings of its own; with ``bindings`` they are
    passed as its ``parameter_set`` (:func:`flat_parameters`). Its rows are
    labelled with each step's start time but hold the values after the step:
    they are relabelled here to the time they hold (``t = h .. n h``, as the
    other engines' rows).

    What fmpy.ssp unpacks goes to a temporary directory removed after the call, through
    ``tempfile.tempdir`` (process-wide for the call's duration: not for concurrent threads).

    Raises
    ------
    EngineError
        If fmpy.ssp fails (it stops with an exception and keeps no rows).
    """
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    ps = ParameterSet(parameters=[Parameter(name=k, value=v) for k, v in flat_parameters(ssp).items()])
    # fmpy.ssp unpacks the archive and its FMUs with tempfile.mkdtemp and removes them only when
    # the run succeeds: they go under a directory of ours, removed either way
    saved = tempfile.tempdir
    with tempfile.TemporaryDirectory(prefix="armcosim-fmpy-ssp-") as tmp:
        tempfile.tempdir = tmp
        try:
            res = simulate_ssp(str(ssp), stop_time=stop_time, step_size=step,
                               parameter_set=ps if bindings else None)
        except Exception as exc:  # fmpy raises plain Exceptions for FMU errors
            raise EngineError(f"fmpy.ssp failed on {ssp}: {exc}") from exc
        finally:
            tempfile.tempdir = saved
    cols = [c for c in res.dtype.names if c != "time"]
    return Results(res["time"] + step, np.column_stack([res[c].astype(float) for c in cols]), cols)
