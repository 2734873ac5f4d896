"""Observers: recorded results (CSV, Parquet), progress bar, per-component timing.

Results format (docs/blocks.md, *Results*): first column ``time``, then one column
per recorded variable named ``<component>.<variable>``, one row per
communication point, the row at ``t`` holding the values at ``t``. Reals are
written in shortest round-trip form (``repr``), so a CSV read back is bit-for-
bit the recorded array; Integers as integers, Booleans as 0/1. Parquet keeps
the types (float64, int32, bool).
"""

from __future__ import annotations

import contextlib
import csv
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import BadFileError, MissingFileError
from .outputs import RESULTS, OutputPathError, commit, discard, temporary_for
from .signals import deferred

_NP = {"Real": np.float64, "Integer": np.int64, "Boolean": np.bool_}


@dataclass
class ComponentTiming:
    """Where one component's time went (seconds, wall clock).

    Measured around every fmi2 call the master makes on the component: its
    fmi2Get*/fmi2Set* at a communication point and the fmi2DoStep that
    follows, less the clock's own cost per reading (native loop; the Python
    loop's figures include the ctypes call, about a microsecond each). Work
    an FMU does lazily (outputs computed when read) is therefore counted
    where it happens, so ``mean`` is the cost of one communication step of
    the FMU as ``benchmarks/bench_fmu.py`` measures it.

    Attributes
    ----------
    calls : int
        Communication steps (fmi2DoStep calls).
    total : float
        Time inside the component's fmi2 calls over the run.
    max : float
        Most time at one communication step.
    do_step : float
        Of ``total``, the time inside fmi2DoStep.
    """

    calls: int
    total: float
    max: float
    do_step: float = 0.0

    @property
    def mean(self) -> float:
        """Time per communication step (s)."""
        return self.total / self.calls if self.calls else 0.0


class Results:
    """Recorded time series of one run.

    Parameters
    ----------
    time : numpy.ndarray
        Communication points (s).
    data : numpy.ndarray
        Shape ``(len(time), len(columns))``, float64.
    columns : list of str
        ``component.variable`` names (without ``time``).
    types : list of str, optional
        FMI type per column (``Real``, ``Integer``, ``Boolean``).

    Attributes
    ----------
    timing : dict of str to ComponentTiming
        Per-component doStep statistics (when measured).
    complete : bool
        False when the run stopped early (error or interrupt).
    error : str or None
        Why the run stopped early.
    """

    def __init__(self, time, data, columns, types=None, *, timing=None, complete=True, error=None, meta=None):
        self.time = np.asarray(time, dtype=np.float64)
        self._data = np.asarray(data, dtype=np.float64).reshape(len(self.time), len(columns))
        self.columns = list(columns)
        self.types = list(types) if types is not None else ["Real"] * len(self.columns)
        self._index = {c: i for i, c in enumerate(self.columns)}
        self.timing: dict = timing or {}
        self.complete = complete
        self.error = error
        self.meta: dict = meta or {}

    def __len__(self):
        return len(self.time)

    def __contains__(self, name):
        return name in self._index or name == "time"

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time":
            return self.time
        try:
            i = self._index[name]
        except KeyError:
            import difflib

            near = difflib.get_close_matches(name, self.columns, n=3, cutoff=0.5)
            hint = f" (closest: {', '.join(near)})" if near else ""
            raise KeyError(f"no recorded column {name!r}{hint}") from None
        col = self._data[:, i]
        return col if self.types[i] == "Real" else col.astype(_NP[self.types[i]])

    def __repr__(self):
        status = "complete" if self.complete else f"partial: {self.error}"
        return f"<Results {len(self)} rows x {len(self.columns)} columns, {status}>"

    @property
    def data(self) -> np.ndarray:
        """The raw float64 array (rows x columns, without time)."""
        return self._data

    def column_numbers(self, names) -> list[int]:
        """The columns of :attr:`data` that hold ``names``.

        Raises
        ------
        KeyError
            A name that was not recorded (the first one).
        """
        index = self._index
        try:
            return [index[n] for n in names]
        except KeyError as err:
            raise KeyError(f"no recorded column {err.args[0]!r}") from None

    # ---------------------------------------------------------------- files
    def to_csv(self, path) -> Path:
        """Write the CSV format of the module docstring (atomically, see :mod:`cosim.outputs`)."""
        with ResultsWriter(path, self.columns, self.types, fmt="csv") as w:
            w.write(self.time, self._data)
        return Path(path)

    def to_parquet(self, path) -> Path:
        """Write a Parquet file (typed columns; metadata: FMI types), atomically."""
        with ResultsWriter(path, self.columns, self.types, fmt="parquet") as w:
            w.write(self.time, self._data)
        return Path(path)

    def save(self, path) -> Path:
        """Write by extension: ``.parquet``/``.pq`` as Parquet, ``.csv`` as CSV; anything else is refused."""
        with ResultsWriter(path, self.columns, self.types) as w:
            w.write(self.time, self._data)
        return Path(path)


def results_format(path) -> str:
    """``"csv"`` or ``"parquet"`` by the extension of ``path``.

    Raises
    ------
    cosim.outputs.OutputPathError
        For any other extension (``x.txt`` is not silently written as CSV).
    """
    suffix = Path(path).suffix.lower()
    if suffix not in RESULTS:
        raise OutputPathError(f"{path}: unknown extension {suffix or '(none)'!r}; use {' or '.join(RESULTS)} "
                              "(results)")
    return "csv" if suffix == ".csv" else "parquet"


class ResultsWriter:
    """Streams rows into a results file while a run goes.

    The rows go to a unique temporary file next to ``path`` (see
    :mod:`cosim.outputs`); :meth:`close` renames it over ``path``, so the
    file at ``path`` is always complete and readable, whether the run
    finished, failed or was interrupted, and a second Ctrl-C during the final
    flush is held back until the rename is done (:func:`cosim.signals.deferred`).

    Parameters
    ----------
    path : path-like
        ``.csv``, or ``.parquet``/``.pq``.
    columns, types : list of str
        Column names (without ``time``) and FMI types.
    fmt : {"csv", "parquet"}, optional
        Force a format (default: by extension, see :func:`results_format`).
    """

    def __init__(self, path, columns, types, fmt: str | None = None):
        self.path = Path(path)
        self.fmt = fmt or results_format(path)
        self.columns, self.types = list(columns), list(types)
        self.rows = 0
        self._tmp = temporary_for(self.path)
        self._writer = None
        self._file = None
        try:
            if self.fmt == "csv":
                self._file = open(self._tmp, "w", newline="")
                self._file.write(",".join(["time"] + self.columns) + "\n")
                self._conv = [repr if t == "Real" else (lambda v: str(int(v))) for t in self.types]
            else:
                import pyarrow.parquet as pq

                self._schema = _arrow_table([], np.zeros((0, len(self.columns))), self.columns, self.types).schema
                self._writer = pq.ParquetWriter(self._tmp, self._schema)
        except BaseException:
            self._abandon()
            raise

    def write(self, times, data) -> None:
        """Append rows (``times`` and the matching rows of ``data``)."""
        if self._tmp is None:
            raise ValueError(f"{self.path}: results file already closed")
        if len(times) == 0:
            return
        with deferred(), self._writing():
            if self.fmt == "csv":
                lines = []
                for t, row in zip(np.asarray(times).tolist(), np.asarray(data).tolist()):
                    lines.append(",".join([repr(t)] + [c(v) for c, v in zip(self._conv, row)]))
                    if len(lines) >= 4096:
                        self._file.write("\n".join(lines) + "\n")
                        lines = []
                if lines:
                    self._file.write("\n".join(lines) + "\n")
            else:
                self._writer.write_table(_arrow_table(times, data, self.columns, self.types, self._schema))
            self.rows += len(times)

    def close(self) -> Path:
        """Finish the file and rename it over ``path`` (a second call does nothing)."""
        if self._tmp is None:
            return self.path
        with deferred():
            try:
                with self._writing():
                    if self._file is not None:
                        self._file.close()
                    if self._writer is not None:
                        self._writer.close()
            except BaseException:
                self._abandon()
                raise
            tmp, self._tmp = self._tmp, None
            commit(tmp, self.path)
        return self.path

    @contextlib.contextmanager
    def _writing(self):
        """A full disk or a vanished directory is one line naming the file, not a traceback."""
        try:
            yield
        except OSError as exc:
            self._abandon()
            raise OutputPathError(f"{self.path}: writing the results failed ({exc.strerror or exc})") from None

    def abandon(self) -> None:
        """Drop the temporary file; ``path`` stays as it was."""
        self._abandon()

    def _abandon(self) -> None:
        for f in (self._file, self._writer):
            with contextlib.suppress(Exception):
                if f is not None:
                    f.close()
        if self._tmp is not None:
            discard(self._tmp)
            self._tmp = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self._abandon()
        return False


def _arrow_table(times, data, columns, types, schema=None):
    import pyarrow as pa

    data = np.asarray(data, dtype=np.float64).reshape(len(times), len(columns))
    arrays = [pa.array(np.asarray(times, dtype=np.float64))]
    for i, t in enumerate(types):
        col = data[:, i]
        arrays.append(pa.array(col if t == "Real" else col.astype(np.int32 if t == "Integer" else np.bool_)))
    if schema is not None:
        return pa.Table.from_arrays(arrays, schema=schema)
    table = pa.Table.from_arrays(arrays, names=["time"] + list(columns))
    return table.replace_schema_metadata({"armcosim.types": ",".join(types)})


def read_results(path) -> Results:
    """Read a results file written by :meth:`Results.to_csv` or :meth:`Results.to_parquet`.

    Raises
    ------
    cosim.errors.MissingFileError, cosim.errors.BadFileError
        A missing file; a directory, binary data, a corrupt Parquet file or a
        table that is not numeric, has no ``time`` column, names a column twice,
        has a row of another length or a time that is not finite or goes back,
        naming the file (and the line or column).
    """
    path = Path(path)
    try:
        if path.is_dir():
            raise BadFileError(f"{path}: is a directory, not a results file")
        with open(path, "rb") as f:
            magic = f.read(4)
    except FileNotFoundError:
        raise MissingFileError(f"{path}: results file not found") from None
    except OSError as exc:
        raise BadFileError(f"{path}: cannot read the results file ({exc.strerror or exc})") from None
    if magic == b"PAR1":
        return _read_parquet(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            try:
                header = next(reader)
            except StopIteration:
                raise BadFileError(f"{path}: empty results file") from None
            if not header or header[0] != "time":
                raise BadFileError(f"{path}: first column is {header[:1]}, expected 'time'")
            rows = list(reader)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise BadFileError(f"{path}: binary data, neither a results CSV nor Parquet; give the file written by "
                           "armcosim run --out") from None
    _check_header(path, header)
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise BadFileError(f"{path}: line {i + 2} has {len(row)} field{'' if len(row) == 1 else 's'}, "
                               f"the header {len(header)}; "
                               "a results table has one value per column in every row")
    try:
        arr = np.array(rows, dtype=np.float64).reshape(len(rows), len(header))
    except ValueError:
        raise BadFileError(f"{path}: not a numeric results table ({_first_non_number(rows, header)})") from None
    _check_time(path, arr[:, 0])
    cols = header[1:]
    types = []
    for i in range(len(cols)):
        col = [r[i + 1] for r in rows[:50]]
        types.append("Integer" if col and all(c.lstrip("-").isdigit() for c in col) else "Real")
    return Results(arr[:, 0], arr[:, 1:], cols, types)


def _check_header(path: Path, names) -> None:
    """Refuse a column name used twice (which of the two would be read is a guess)."""
    seen = {}
    for i, name in enumerate(names):
        if name in seen:
            raise BadFileError(f"{path}: column '{name}' appears twice (columns {seen[name] + 1} and {i + 1})")
        seen[name] = i


def _check_time(path: Path, time: np.ndarray, where: str = "line", first: int = 2) -> None:
    """Refuse a time column that is not a number everywhere or goes back (``where first`` names
    the first data row: CSV line 2, Parquet row 1)."""
    bad = np.flatnonzero(~np.isfinite(time))
    if bad.size:
        raise BadFileError(f"{path}: time is {time[bad[0]]:g} on {where} {bad[0] + first}; every row needs a "
                           "finite time")
    back = np.flatnonzero(np.diff(time) < 0)
    if back.size:
        i = back[0] + 1
        raise BadFileError(f"{path}: time goes back on {where} {i + first} ({time[i]:g} s after {time[i - 1]:g} s); "
                           "a results table is in time order")


def _first_non_number(rows, header) -> str:
    """Where a CSV table first holds something that is not a number."""
    for i, row in enumerate(rows):
        for name, cell in zip(header, row):
            try:
                float(cell)
            except ValueError:
                return f"line {i + 2}, column '{name}': {cell!r}"
    return "a cell that is not a number"


def _read_parquet(path: Path) -> Results:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        _check_header(path, pq.read_schema(path).names)   # (before read_table, which fails on a name twice)
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        text = str(exc).strip().splitlines()
        raise BadFileError(f"{path}: unreadable results file (corrupt Parquet: {text[0] if text else exc})") from None
    names = table.column_names
    if not names or names[0] != "time":
        raise BadFileError(f"{path}: first column is {names[:1]}, expected 'time'")
    meta = table.schema.metadata or {}
    cols = names[1:]
    types = meta.get(b"armcosim.types", b"").decode(errors="replace").split(",") if cols else []
    if len(types) != len(cols):
        types = ["Real"] * len(cols)
    try:
        data = np.column_stack([table.column(c).to_numpy().astype(np.float64) for c in cols]) if cols \
            else np.zeros((table.num_rows, 0))
        time = table.column("time").to_numpy().astype(np.float64)
    except (pa.ArrowException, TypeError, ValueError) as exc:
        raise BadFileError(f"{path}: not a numeric results table ({exc})") from None
    _check_time(path, time, "row", 1)
    return Results(time, data, cols, types)


#: A run shows its progress bar (by default) once it has taken this long (s).
PROGRESS_DELAY = 2.0


class Progress:
    """A tqdm progress bar over communication points on stderr (no-op when disabled).

    ``enabled=None`` (the default of ``simulate`` and ``armcosim run``) shows the
    bar only when stderr is a terminal, and only once the run has taken
    :data:`PROGRESS_DELAY` s: short runs stay quiet, pipes and log files never
    get one. ``True`` shows it from the start, ``False`` never.
    """

    def __init__(self, total: int, enabled: bool | None, desc: str = "cosim"):
        delay = 0.0
        if enabled is None:
            enabled, delay = _stderr_is_terminal(), PROGRESS_DELAY
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="step", unit_scale=True, leave=False, delay=delay,
                            file=sys.stderr)

    def update(self, n: int):
        if self.bar is not None:
            self.bar.update(n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _stderr_is_terminal() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):   # replaced or closed stderr
        return False


def timing_table(timing: dict) -> str:
    """Per-component timing (:class:`ComponentTiming`) as aligned text: steps, total, per step, of which
    doStep, and the most at one step."""
    lines = [f"{'component':<14}{'steps':>10}{'total s':>11}{'us/step':>10}{'doStep':>10}{'max us':>10}"]
    for name, t in timing.items():
        lines.append(f"{name:<14}{t.calls:>10}{t.total:>11.4f}{t.mean * 1e6:>10.3f}"
                     f"{(t.do_step / t.calls if t.calls else 0.0) * 1e6:>10.3f}{t.max * 1e6:>10.3f}")
    return "\n".join(lines)


@dataclass
class Recorder:
    """Preallocated row storage filled by the execution in chunks."""

    n_rows: int
    n_cols: int
    data: np.ndarray = field(init=False)
    rows: int = 0

    def __post_init__(self):
        self.data = np.empty((self.n_rows, self.n_cols), dtype=np.float64)
