"""Detection metrics of an FDI run: ``evaluate(results) -> Metrics``, ``armcosim evaluate``.

Everything comes from the run's own record (a results object, or a CSV or
Parquet file written by ``armcosim run --out``): the truth is
``<truth>.fault_active[1..6]`` (the sensors block), the detector's verdict its
``alarm``, ``sensor`` and, when it has them, ``faulty[1..6]``. Definitions in
full, with the reasons for each rule: ``docs/FDI.md``.

Samples
-------
The detector's samples are the rows at ``t_k = k * Ts`` (the first row of a
repeated time, so a record at 1 ms counts each sample once) **strictly before
the record's last row**: a run of ``T`` s ends with the row at ``t = T``, the
end point of the last sample interval, which is the first sample of the next
lap, not one of this run's. One lap (6.28 s at 10 ms) is therefore 628
samples, ``k = 0..627``, as in the paper (and as ``fit-fdi`` fits).

The detector's verdict on sample k (``alarm``, ``sensor``, ``faulty[1..6]``)
is the value it *holds over the sample interval*: the last row before
``t_{k+1}`` when the record is finer than ``Ts``, else the row at ``t_k``
(:func:`held_rows`). A sampled block holds its outputs between sample
instants, so under Gauss-Seidel both rows are the same. Under a Jacobi
master that exchanges faster than the detector samples (``fdi_closed_loop``:
1 ms), the row at ``t_k`` holds outputs the wrapper evaluated *before* the
master set that instant's inputs (the previous sample seen again); from
``t_k + h`` on the row holds the committed verdict of sample k. At an exchange
of ``Ts`` itself there is no row in between, and the row at ``t_k`` holds the
verdict of sample k-1: that one-sample latency is the master's and is
measured as such. The truth, the measurements and the reference are read at
``t_k``.

Windows
-------
Every fault-free sample falls in exactly one of

* the **start-up** window, ``t < startup`` (default :data:`STARTUP`, the
  transient fit-fdi leaves out);
* a **post-fault** window: the ``post_window`` s (default 0.5) after a fault
  ends (``t_off``), cut at the next onset of any fault;
* **nominal** operation: every other fault-free sample.

``false_alarm_rate`` is the alarmed share of the fault-free samples after
start-up (nominal and post-fault together); each window's rate is reported
as well.

Sustained alarms
----------------
Detection delay of a fault episode (a maximal run of samples with one channel
faulty): from the episode's first sample to the *first sample of the first
run of* ``sustain`` (default :data:`SUSTAIN` = 3) *consecutive alarmed
samples* inside it (all of its samples if it is shorter). Isolation delay: the
same with samples that alarm and name the channel. A lone false alarm that
happens to fall on the onset is therefore not a 0 ms detection.

The alarm's end after ``t_off`` (``Episode.alarm_end``): the time from the
first fault-free sample to the end of the last alarm inside the post-fault
window; 0 when there is none, ``None`` when the window's last sample still
alarms (the alarm has not ended).

Isolation
---------
The channels a sample *names*: ``faulty[1..6]`` when the detector has these
outputs, else ``{sensor}``; only on alarmed samples. A sample's isolation is
right when the named set equals the set of faulty channels (so with one
output ``sensor`` a two-fault sample is never isolated right). Reported:
``isolation_accuracy`` (right share of the alarmed faulty samples), per
faulty channel the share of its alarmed samples naming it, the share of
alarmed faulty samples naming a healthy channel, and on samples with several
faulty channels (from ``settle``, default 0.1 s, after such a stretch
starts) the shares in which every faulty channel is named and in which a
healthy one is.

Visible samples
---------------
A faulty sample on channel ``c`` is *visible* when the fault's effect on the
channel exceeds ``visible_k`` (default :data:`VISIBLE_K` = 3) noise stds. The
effect is ``z_c`` minus the fault-free signal, the true value the sensor
sampled: the sensors block's inputs ``<truth>.q[i]``, ``dq[i]``, ``ddq[i]`` if
recorded, else the plant's outputs ``plant.q[i]`` ... (recorded by default).
The reference may lag the sample by a communication step or a sample (a
Jacobi master delivers the previous sample): the lag of 0..:data:`MAX_LAG`
samples that fits the fault-free samples best is used, one for all channels
(they are sampled together; :func:`best_lags`), unless ``lags`` are given. The
difference ``z_c - reference`` is the effect plus one noise draw; its centred
moving mean over :data:`EFFECT_WINDOW` samples inside the episode estimates
the effect (noise std down by 3). The noise std is ``sigma`` if given, else
estimated from the same difference on fault-free samples after start-up
(1.4826 x median absolute deviation). Without a reference the visible
figures are NaN and the table says what to record.
"""
from __future__ import annotations

import bisect
import json
import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from models.channels import CHANNELS, N_CHANNELS, SAMPLE_PERIOD
from workflows.errors import EvaluateError

#: Default start-up window (s): the nn scenario's transient (fit-fdi leaves it out too).
STARTUP = 0.5
#: Default number of consecutive alarmed samples that make an alarm sustained.
SUSTAIN = 3
#: Default length of the post-fault window (s).
POST_WINDOW = 0.5
#: Default visibility threshold (noise stds).
VISIBLE_K = 3.0
#: Default settling time (s) before the several-faulty-channels figures count a sample.
SETTLE = 0.1
#: Samples of the centred moving mean that estimates a fault's effect.
EFFECT_WINDOW = 9
#: Largest lag (samples) of the reference signal behind the measurement that is tried.
MAX_LAG = 2




# ---------------------------------------------------------------- rules and samples
@dataclass(frozen=True)
class Rules:
    """The evaluation's conventions (see the module docstring).

    Attributes
    ----------
    startup : float
        End of the start-up window (s).
    sustain : int
        Consecutive alarmed samples that make a sustained alarm.
    post_window : float
        Length of the post-fault window after each ``t_off`` (s).
    visible_k : float
        Visibility threshold in noise stds.
    settle : float
        Samples with several faulty channels count in ``all_named_multi`` and
        ``healthy_named_multi`` from this long after such a stretch starts (s).
    ts : float
        Sample period (s).
    """

    startup: float = STARTUP
    sustain: int = SUSTAIN
    post_window: float = POST_WINDOW
    visible_k: float = VISIBLE_K
    settle: float = SETTLE
    ts: float = SAMPLE_PERIOD

    def __post_init__(self):
        if not (math.isfinite(self.startup) and self.startup >= 0):
            raise EvaluateError(f"evaluate: --startup {self.startup:g} must be a time >= 0 s")
        if int(self.sustain) != self.sustain or self.sustain < 1:
            raise EvaluateError(f"evaluate: --sustain {self.sustain} must be a positive integer "
                                "(consecutive alarmed samples)")
        if not (math.isfinite(self.post_window) and self.post_window >= 0):
            raise EvaluateError(f"evaluate: --post-window {self.post_window:g} must be a time >= 0 s")
        if not (math.isfinite(self.visible_k) and self.visible_k > 0):
            raise EvaluateError(f"evaluate: --visible-k {self.visible_k:g} must be a positive "
                                "number of noise stds")
        if not (math.isfinite(self.settle) and self.settle >= 0):
            raise EvaluateError(f"evaluate: --settle {self.settle:g} must be a time >= 0 s")
        if not self.ts > 0:
            raise EvaluateError(f"evaluate: sample period {self.ts:g} s must be positive")


def sample_rows(time, ts: float = SAMPLE_PERIOD) -> np.ndarray:
    """Indices of the rows recorded at sample instants ``k * ts`` (first one if repeated)."""
    time = np.asarray(time, dtype=float)
    k = np.round(time / ts)
    idx = np.flatnonzero(np.abs(time - k * ts) <= 1e-6 * ts)
    if idx.size < 2 or np.all(k[idx[1:]] > k[idx[:-1]]):     # no repeated instant (the usual record)
        return idx
    _, first = np.unique(k[idx], return_index=True)
    return idx[first]


def held_rows(time, rows, ts: float = SAMPLE_PERIOD) -> np.ndarray:
    """For each sample row ``rows[k]`` (at ``t_k``), the row holding the value over its interval.

    The last row strictly before ``t_k + ts`` when the record has rows between the
    two instants, else ``rows[k]`` itself (see the module docstring).
    """
    time = np.asarray(time, dtype=float)
    rows = np.asarray(rows, dtype=int)
    if rows.size == 0:
        return rows
    if (rows.size == time.size - 1 and rows[-1] - rows[0] == rows.size - 1
            and time[-1] >= time[rows[-1]] + ts - 1e-6 * ts):
        return rows              # a record of the sample instants and the end point: nothing in between
    t_k = time[rows]
    last = np.searchsorted(time, t_k + ts - 1e-6 * ts, side="left") - 1
    inside = time[np.maximum(last, 0)] > t_k + 1e-6 * ts
    return np.where(inside & (last > rows), last, rows)


def lap_rows(time, ts: float = SAMPLE_PERIOD) -> np.ndarray:
    """The sample rows of a record: :func:`sample_rows` strictly before its last row (the end point)."""
    time = np.asarray(time, dtype=float)
    rows = sample_rows(time, ts)
    if time.size:
        rows = rows[time[rows] < time[-1] - 1e-6 * ts]
    return rows


@dataclass
class Series:
    """A run at its sample instants, as :func:`compute` reads it.

    Attributes
    ----------
    t : ndarray (n,)
    truth : ndarray (n, 6) of bool
        Faulty channels.
    alarm : ndarray (n,) of bool
    sensor : ndarray (n,) of int
        0..6.
    faulty : ndarray (n, 6) of bool, optional
        The detector's set-valued isolation; None when it has no such outputs.
    z : ndarray (n, 6), optional
        Measured channels.
    reference : ndarray (n, 6), optional
        The fault-free signal the sensors sampled (see the module docstring).
    """

    t: np.ndarray
    truth: np.ndarray
    alarm: np.ndarray
    sensor: np.ndarray
    faulty: np.ndarray | None = None
    z: np.ndarray | None = None
    reference: np.ndarray | None = None


# ---------------------------------------------------------------- results
@dataclass(frozen=True)
class Episode:
    """One fault episode on one channel (times in s).

    ``t_off`` is the time of the first sample after the episode (or the last
    sample + Ts); ``delay`` and ``isolation_delay`` are measured to the first
    sample of a sustained alarm (``None``: none inside the episode);
    ``alarm_end`` is the time from ``t_off`` to the end of the alarm in the
    post-fault window (``None``: still alarming at its end, or no post-fault
    window because the run or the next fault follows at once);
    ``post_samples`` that window's length.
    """

    channel: int
    t_on: float
    t_off: float
    samples: int
    delay: float | None
    isolation_delay: float | None
    alarm_end: float | None = None
    post_samples: int = 0
    visible: int = 0

    @property
    def detected(self) -> bool:
        return self.delay is not None


@dataclass
class ChannelMetrics:
    """Figures of one faulty channel over the samples where it is faulty (NaN: no such sample)."""

    channel: int
    samples: int
    detection_rate: float
    isolation_accuracy: float      # share of its alarmed samples that name it
    visible: int = 0
    detection_rate_visible: float = float("nan")
    isolation_accuracy_visible: float = float("nan")


@dataclass
class Metrics:
    """Per-sample and per-episode detection metrics (see the module docstring)."""

    detector: str
    n_samples: int
    n_faulty: int
    n_fault_free: int
    detection_rate: float
    false_alarm_rate: float
    isolation_accuracy: float
    confusion: np.ndarray
    rules: Rules = field(default_factory=Rules)
    named_by: str = "sensor"
    detection_rate_by_channel: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    episodes: list = field(default_factory=list)
    multi_fault_samples: int = 0
    window_samples: dict = field(default_factory=dict)
    false_alarm_rate_startup: float = float("nan")
    false_alarm_rate_nominal: float = float("nan")
    false_alarm_rate_post: float = float("nan")
    healthy_named: float = float("nan")
    all_named_multi: float = float("nan")
    healthy_named_multi: float = float("nan")
    n_visible: int = 0
    detection_rate_visible: float = float("nan")
    isolation_accuracy_visible: float = float("nan")
    sigma: list = field(default_factory=list)
    sigma_source: str = ""
    reference: str = ""
    reference_lag: list = field(default_factory=list)

    @property
    def labels(self) -> list[str]:
        """Row and column labels of :attr:`confusion`."""
        return ["none"] + [f"z[{i}]" for i in range(1, N_CHANNELS + 1)]

    @property
    def worst_alarm_end(self) -> float | None:
        """The longest :attr:`Episode.alarm_end` (``inf`` if an alarm never ended; None: no fault ended)."""
        ends = [e.alarm_end for e in self.episodes if e.post_samples]
        if not ends:
            return None
        return math.inf if any(v is None for v in ends) else max(ends)

    def to_dict(self) -> dict:
        """Plain values (for tables, JSON, campaign frames)."""
        out = {k: v for k, v in vars(self).items() if k not in ("confusion", "rules", "channels", "episodes")}
        out.update(confusion=self.confusion.tolist(), rules=asdict(self.rules),
                   channels={c: asdict(m) for c, m in self.channels.items()},
                   episodes=[asdict(e) | {"detected": e.detected} for e in self.episodes])
        return out

    def table(self) -> str:
        """A human-readable report."""
        pct = lambda v: "   n/a" if v is None or math.isnan(v) else f"{100 * v:6.2f} %"  # noqa: E731
        ms = lambda v: "n/a" if v is None else f"{1000 * v:.0f} ms"  # noqa: E731
        r, w = self.rules, self.window_samples
        lines = [f"detector {self.detector}: {self.n_samples} samples, {self.n_faulty} faulty, "
                 f"{self.n_fault_free} fault-free (isolation read from {self.named_by})",
                 f"  detection rate            {pct(self.detection_rate)}",
                 f"  false alarms after start-up {pct(self.false_alarm_rate)}  "
                 f"({w.get('nominal', 0) + w.get('post', 0)} samples)",
                 f"    start-up (t < {r.startup:g} s)   {pct(self.false_alarm_rate_startup)}  "
                 f"({w.get('startup', 0)} samples)",
                 f"    nominal                 {pct(self.false_alarm_rate_nominal)}  ({w.get('nominal', 0)} samples)",
                 f"    post-fault ({r.post_window:g} s)     {pct(self.false_alarm_rate_post)}  "
                 f"({w.get('post', 0)} samples)",
                 f"  isolation accuracy        {pct(self.isolation_accuracy)}  (named set = faulty set)",
                 f"  healthy channel named     {pct(self.healthy_named)}  (of alarmed faulty samples)"]
        if self.multi_fault_samples:
            lines += [f"  several faulty channels: {self.multi_fault_samples} samples; from {1000 * r.settle:.0f} ms "
                      f"on, all named in {pct(self.all_named_multi).strip()}, a healthy one named in "
                      f"{pct(self.healthy_named_multi).strip()}"]
        if self.reference:
            sig = ", ".join(f"{s:.3g}" for s in self.sigma)
            lines += [f"  visible samples (effect > {r.visible_k:g} noise std): {self.n_visible}; "
                      f"detection {pct(self.detection_rate_visible).strip()}, isolation "
                      f"{pct(self.isolation_accuracy_visible).strip()}",
                      f"    reference {self.reference} (lag {self.reference_lag} samples); noise std "
                      f"{self.sigma_source}: [{sig}]"]
        else:
            lines.append("  visible samples: n/a (record the sensors' inputs or the plant's q, dq, ddq)")
        if self.channels:
            lines.append("  per faulty channel      samples  detection  isolation    visible  det. vis.  iso. vis.")
            for c, m in sorted(self.channels.items()):
                lines.append(f"    z[{c}]              {m.samples:9d}   {pct(m.detection_rate)}   "
                             f"{pct(m.isolation_accuracy)} {m.visible:9d}   {pct(m.detection_rate_visible)}   "
                             f"{pct(m.isolation_accuracy_visible)}")
        lines.append("confusion (rows: true channel, columns: named channel `sensor`)")
        lines.append("          " + "".join(f"{lab:>7}" for lab in self.labels))
        for lab, row in zip(self.labels, self.confusion):
            lines.append(f"  {lab:>7} " + "".join(f"{int(v):7d}" for v in row))
        if self.multi_fault_samples:
            lines.append(f"  ({self.multi_fault_samples} samples with several faulty channels left out)")
        if self.episodes:
            lines.append(f"episodes (delays to the first of {r.sustain} consecutive alarmed samples)")
            for e in self.episodes:
                d = "missed" if e.delay is None else f"detected after {ms(e.delay)}"
                i = "never isolated" if e.isolation_delay is None else f"isolated after {ms(e.isolation_delay)}"
                end = ("" if not e.post_samples else
                       ", no alarm after t_off" if e.alarm_end == 0 else
                       f", alarm over {ms(e.alarm_end)} after t_off" if e.alarm_end is not None else
                       f", alarm not over {1000 * e.post_samples * r.ts:.0f} ms after t_off")
                lines.append(f"  z[{e.channel}] {e.t_on:7.3f}-{e.t_off:7.3f} s ({e.samples} samples): "
                             f"{d}, {i}{end}")
        return "\n".join(lines)


# ---------------------------------------------------------------- the computation
def _rate(hits, total):
    return float(hits) / float(total) if total else float("nan")


def sustained_start(hit, m: int) -> int | None:
    """Index of the first sample starting ``m`` consecutive true values (all, if fewer); None if none."""
    hit = np.asarray(hit, dtype=bool)
    need = min(int(m), hit.size)
    if need == 0:
        return None
    # where need values in a row start (the first such place starts a run: nothing true precedes it)
    run = hit[:hit.size - need + 1].copy()
    for k in range(1, need):
        run &= hit[k:hit.size - need + 1 + k]
    first = int(run.argmax())
    return first if run[first] else None


def _run_edges(mask) -> tuple[np.ndarray, np.ndarray]:
    """Starts and stops of the maximal runs of true values in a 1-d bool mask."""
    padded = np.zeros(mask.size + 2, bool)
    padded[1:-1] = mask
    edges = np.flatnonzero(padded[1:] != padded[:-1])        # start, stop, start, stop, ...
    return edges[::2], edges[1::2]


def runs_of(mask) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of the maximal runs of true values in a 1-d mask."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return []
    starts, stops = _run_edges(mask)
    return list(zip(starts.tolist(), stops.tolist()))


def channel_runs(truth, codes=None) -> list[list[tuple[int, int]]]:
    """:func:`runs_of` each channel (column) of ``truth``: the episodes, per channel.

    ``codes`` is ``_codes(truth)`` when the caller has it (it tells which channels are ever true).
    """
    truth = np.asarray(truth, dtype=bool)
    ever = int(np.bitwise_or.reduce(_codes(truth) if codes is None else codes)) if len(truth) else 0
    return [runs_of(truth[:, c]) if ever >> c & 1 else [] for c in range(truth.shape[1])]


#: A row of six channel flags as one byte (bit c: channel c + 1), its number of set bits and its lowest one.
_POPCOUNT = np.array([bin(i).count("1") for i in range(1 << N_CHANNELS)], dtype=np.int64)
_LOWEST = np.array([(i & -i).bit_length() - 1 if i else 0 for i in range(1 << N_CHANNELS)], dtype=np.int64)
_BITS = (1 << np.arange(N_CHANNELS)).astype(np.uint8)


def _codes(mask) -> np.ndarray:
    """One byte per row of an (n, 6) bool mask: bit c set where column c is true."""
    return np.asarray(mask, dtype=bool).view(np.uint8) @ _BITS


def first_channel(mask) -> np.ndarray:
    """The first true channel (1-based) of each row of an (n, 6) bool mask; 0 where none is."""
    return _first_of(_codes(mask))


def _first_of(codes) -> np.ndarray:
    return np.where(codes != 0, _LOWEST[codes] + 1, 0)


def windows(t, truth, rules: Rules, runs=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Masks of the start-up and post-fault samples, and each episode's post-fault window.

    ``runs`` is :func:`channel_runs` of ``truth`` (computed if not given).

    Returns
    -------
    startup, post : ndarray of bool
        Fault-free samples in the start-up window / in a post-fault window
        (start-up wins where both apply).
    spans : dict
        ``(channel, start) -> (b, e)``: the post-fault window of the episode of
        ``channel`` starting at sample ``start`` is samples ``b .. e-1``.
    """
    truth = np.asarray(truth, dtype=bool)
    return _windows(np.asarray(t, dtype=float), truth.any(axis=1), rules,
                    channel_runs(truth) if runs is None else runs)


def in_startup(t, startup: float = STARTUP):
    """Which sample instants ``t`` lie in the start-up window ``t < startup`` (to a nanosecond:
    an instant that rounds a hair below ``startup`` is not in it)."""
    return np.asarray(t, dtype=float) < startup - 1e-9


def _windows(t, faulty, rules, runs):
    n = len(t)
    startup = (~faulty) & in_startup(t, rules.startup)
    post = np.zeros(n, bool)
    # the onsets of "some channel faulty": the episodes' starts that follow a fault-free sample
    onsets = sorted({a for episodes in runs for a, _ in episodes if a == 0 or not faulty[a - 1]})
    width = int(round(rules.post_window / rules.ts))
    spans = {}
    for c, episodes in enumerate(runs):
        for a, b in episodes:
            if b >= n or faulty[b]:
                spans[(c + 1, a)] = (b, b)
                continue
            nxt = bisect.bisect_right(onsets, b)
            e = min(b + width, n, onsets[nxt] if nxt < len(onsets) else n)
            spans[(c + 1, a)] = (b, e)
            post[b:e] = True
    post &= ~startup
    return startup, post, spans


def named_channels(series: Series) -> np.ndarray:
    """(n, 6) bool: the channels each alarmed sample names (``faulty[k]``, else ``sensor``)."""
    n = len(series.t)
    if series.faulty is not None:
        return np.asarray(series.faulty, bool) & series.alarm[:, None]
    named = np.zeros((n, N_CHANNELS), bool)
    rows = np.flatnonzero(series.alarm & (series.sensor > 0))
    named[rows, series.sensor[rows] - 1] = True
    return named


def _lagged(x, lag):
    out = np.full_like(x, np.nan, dtype=float)
    out[lag:] = x[:len(x) - lag] if lag else x
    return out


def _mad_std(r):
    r = r[np.isfinite(r)]
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if r.size else float("nan")


def mad_std_columns(r) -> np.ndarray:
    """:func:`_mad_std` of each column of ``r``: all columns in one median when every value is finite."""
    if r.size and np.isfinite(r).all():
        return 1.4826 * np.median(np.abs(r - np.median(r, axis=0)), axis=0)
    return np.array([_mad_std(r[:, c]) for c in range(r.shape[1])])


def best_lags(z, reference, calm) -> list[int]:
    """The lag (0..MAX_LAG samples) of ``reference`` behind ``z`` that fits ``calm`` best, per channel.

    ``calm`` marks the fault-free samples after start-up. The channels are
    sampled together, so they share one lag: the first of least total log
    spread (sum over the channels of the log of the robust std of the calm
    residuals). One lag per channel would let the noise decide where a
    sample's change is small against it (the accelerations: their lag-0 and
    lag-1 spreads differ by a few per cent under a Jacobi master, in either
    direction from one noise draw to the next).

    Returns
    -------
    list of int
        The lag, once per channel.
    """
    z, ref = np.asarray(z, float), np.asarray(reference, float)
    best, best_score = 0, math.inf
    for lag in range(MAX_LAG + 1):
        spread = mad_std_columns((z - _lagged(ref, lag))[calm])
        ok = np.isfinite(spread)                   # a zero spread (a noise-free record) is the best fit
        score = float(np.sum(np.log(np.maximum(spread[ok], 1e-300)))) if ok.any() else math.inf
        if score < best_score:
            best, best_score = lag, score
    return [best] * z.shape[1]


def residuals(series: Series, calm, lags=None) -> tuple[np.ndarray, list]:
    """``z - reference`` per channel at its lag, and the lags.

    ``lags`` (six ints in 0..MAX_LAG) are used as given; default: :func:`best_lags` on ``calm``.
    """
    z, ref = np.asarray(series.z, float), np.asarray(series.reference, float)
    lags = best_lags(z, ref, calm) if lags is None else [int(v) for v in lags]
    if len(lags) != z.shape[1]:
        raise EvaluateError(f"evaluate: {len(lags)} lags for {z.shape[1]} channels")
    if len(set(lags)) == 1:                       # the usual case: one lag for all channels
        return z - _lagged(ref, lags[0]) if lags[0] else z - ref, lags
    res = np.empty_like(z)
    for lag in set(lags):
        cols = [c for c, v in enumerate(lags) if v == lag]
        res[:, cols] = z[:, cols] - _lagged(ref[:, cols], lag)
    return res, lags


@lru_cache(maxsize=256)
def _moving_window(n: int, width: int) -> tuple:
    """Bounds ``lo, hi`` (read-only) of the centred window of each of ``n`` samples, and ``hi - lo``."""
    h = width // 2
    i = np.arange(n)
    lo, hi = np.maximum(i - h, 0), np.minimum(i + h + 1, n)
    counts = hi - lo
    for a in (lo, hi, counts):
        a.flags.writeable = False
    return lo, hi, counts


def effects(res, truth, width: int = EFFECT_WINDOW, runs=None) -> np.ndarray:
    """Fault effect estimates: centred moving mean of ``res`` over ``width`` samples inside each episode.

    ``runs`` is :func:`channel_runs` of ``truth`` (computed if not given).
    """
    out = np.full(res.shape, np.nan)
    for c, episodes in enumerate(channel_runs(truth) if runs is None else runs):
        for a, b in episodes:
            seg = res[a:b, c]
            lo, hi, counts = _moving_window(b - a, width)
            s = np.zeros(b - a + 1)
            if np.isfinite(seg).all():        # the usual case: every window counts all its samples
                np.cumsum(seg, out=s[1:])
                out[a:b, c] = (s[hi] - s[lo]) / counts
                continue
            ok = np.isfinite(seg)
            np.cumsum(np.where(ok, seg, 0.0), out=s[1:])
            k = np.concatenate([[0], np.cumsum(ok)])
            cnt = k[hi] - k[lo]
            out[a:b, c] = np.where(cnt > 0, (s[hi] - s[lo]) / np.maximum(cnt, 1), np.nan)
    return out


def _episodes(series, alarm, named, spans, visible, rules, runs):
    t, ts = series.t, rules.ts
    out = []
    for c, episodes in enumerate(runs):
        for a, b in episodes:
            hit = sustained_start(alarm[a:b], rules.sustain)
            iso = sustained_start(alarm[a:b] & named[a:b, c], rules.sustain)
            t_end = t[b] if b < len(t) else t[b - 1] + ts
            pb, pe = spans[(c + 1, a)]
            end = None
            if pe > pb:
                late = np.flatnonzero(alarm[pb:pe])
                if not late.size:
                    end = 0.0
                elif late[-1] < pe - pb - 1:
                    end = float(t[pb + late[-1]] + ts - t[pb])
            out.append(Episode(channel=c + 1, t_on=float(t[a]), t_off=float(t_end), samples=int(b - a),
                               delay=None if hit is None else float(t[a + hit] - t[a]),
                               isolation_delay=None if iso is None else float(t[a + iso] - t[a]),
                               alarm_end=end, post_samples=int(pe - pb),
                               visible=int(visible[a:b, c].sum()) if visible is not None else 0))
    return sorted(out, key=lambda e: (e.t_on, e.channel))


def compute(series: Series, detector: str = "fdi", rules: Rules | None = None, *, sigma=None,
            reference: str = "", lags=None) -> Metrics:
    """The metrics of one sampled run (see the module docstring).

    Parameters
    ----------
    series : Series
    detector : str
        Name for the report.
    rules : Rules, optional
    sigma : sequence of 6 floats, optional
        Noise std of each channel (default: estimated, see the module docstring).
    reference : str
        Where ``series.reference`` came from (for the report).
    lags : sequence of 6 ints, optional
        Lag (samples) of the reference behind each channel (default: fitted on
        the run's fault-free samples, :func:`best_lags`).
    """
    rules = rules or Rules()
    t, truth, alarm = np.asarray(series.t, float), np.asarray(series.truth, bool), np.asarray(series.alarm, bool)
    sensor = np.asarray(series.sensor, int)
    named = named_channels(series)
    # the faulty and the named set of each sample as one byte: set comparisons are byte comparisons
    true_set, named_set = _codes(truth), _codes(named)
    faulty = true_set != 0
    n_active = _POPCOUNT[true_set]
    runs = channel_runs(truth, true_set)
    startup, post, spans = _windows(t, faulty, rules, runs)
    free_after = ~(faulty | startup)
    nominal = free_after & ~post
    alarmed_faulty = alarm & faulty
    right = alarmed_faulty & (named_set == true_set)
    healthy = alarmed_faulty & ((named_set & ~true_set) != 0)
    multi = n_active >= 2
    settled = np.zeros(len(t), bool)
    for a, b in runs_of(multi):
        settled[a:b] = t[a:b] >= t[a] + rules.settle - 1e-9

    single = n_active <= 1
    true_label = _first_of(true_set)
    cells = (N_CHANNELS + 1) * true_label[single] + np.where(alarm, sensor, 0)[single]
    confusion = np.bincount(cells, minlength=(N_CHANNELS + 1) ** 2).reshape(N_CHANNELS + 1, N_CHANNELS + 1)

    visible, sig, used_lags, source = None, [], [], ""
    if series.z is not None and series.reference is not None:
        calm = free_after if np.count_nonzero(free_after) >= 10 else ~faulty
        res, used_lags = residuals(series, calm, lags)
        sig = ([float(s) for s in sigma] if sigma is not None else
               [float(v) for v in mad_std_columns(res[calm])])
        source = "given" if sigma is not None else "estimated from the fault-free samples"
        eff = effects(res, truth, runs=runs)
        with np.errstate(invalid="ignore"):
            visible = truth & (np.abs(eff) > rules.visible_k * np.asarray(sig)[None, :])
    vis_any = _codes(visible) != 0 if visible is not None else np.zeros(len(t), bool)
    channels = {}
    for c in range(N_CHANNELS):
        if not runs[c]:
            continue
        on = truth[:, c]
        alarmed, naming = alarm & on, alarm & named[:, c]
        n_on, n_alarmed = int(np.count_nonzero(on)), int(np.count_nonzero(alarmed))
        m = ChannelMetrics(channel=c + 1, samples=n_on, detection_rate=_rate(n_alarmed, n_on),
                           isolation_accuracy=_rate(np.count_nonzero(naming & on), n_alarmed))
        if visible is not None:
            v = visible[:, c]
            m.visible, n_alarmed_v = int(np.count_nonzero(v)), int(np.count_nonzero(alarm & v))
            m.detection_rate_visible = _rate(n_alarmed_v, m.visible)
            m.isolation_accuracy_visible = _rate(np.count_nonzero(naming & v), n_alarmed_v)
        channels[c + 1] = m
    # every count in one pass: a row per sample set, its size and its alarmed samples
    sets = np.array([faulty, free_after, startup, nominal, post, right, healthy, settled,
                     settled & ((true_set & ~named_set) == 0), settled & healthy, vis_any, right & vis_any])
    # (one product counts both: every set's samples and its alarmed samples, exact in float64)
    weights = np.ones((len(t), 2))
    weights[:, 1] = alarm
    counts = (sets.astype(np.float64) @ weights).astype(np.int64).T.tolist()
    size, hits = counts[0], counts[1]
    (n_faulty, n_free_after, n_startup, n_nominal, n_post, n_right, n_healthy, n_settled, _, n_settled_healthy,
     n_vis_any, n_right_vis) = size
    a_faulty, a_free_after, a_startup, a_nominal, a_post, _, _, _, a_all_named, _, a_vis_any, _ = hits
    return Metrics(
        detector=detector, n_samples=len(t), n_faulty=n_faulty, n_fault_free=len(t) - n_faulty,
        detection_rate=_rate(a_faulty, n_faulty),
        false_alarm_rate=_rate(a_free_after, n_free_after),
        isolation_accuracy=_rate(n_right, a_faulty),
        confusion=confusion, rules=rules, named_by="faulty[k]" if series.faulty is not None else "sensor",
        detection_rate_by_channel={c: m.detection_rate for c, m in channels.items()},
        channels=channels, episodes=_episodes(series, alarm, named, spans, visible, rules, runs),
        multi_fault_samples=int(np.count_nonzero(multi)),
        window_samples={"startup": n_startup, "nominal": n_nominal, "post": n_post},
        false_alarm_rate_startup=_rate(a_startup, n_startup),
        false_alarm_rate_nominal=_rate(a_nominal, n_nominal),
        false_alarm_rate_post=_rate(a_post, n_post),
        healthy_named=_rate(n_healthy, a_faulty),
        all_named_multi=_rate(a_all_named, n_settled),
        healthy_named_multi=_rate(n_settled_healthy, n_settled),
        n_visible=n_vis_any,
        detection_rate_visible=_rate(a_vis_any, n_vis_any) if visible is not None else float("nan"),
        isolation_accuracy_visible=_rate(n_right_vis, a_vis_any) if visible is not None else float("nan"),
        sigma=sig, sigma_source=source, reference=reference if visible is not None else "", reference_lag=used_lags)


# ---------------------------------------------------------------- reading a record
def read(path):
    """A results file (CSV or Parquet, as written by ``armcosim run --out``) as a results object.

    Raises
    ------
    EvaluateError
        Missing file, a directory, an empty file, or data that is neither.
    """
    from cosim import read_results
    from cosim.errors import CosimError
    path = Path(path)
    if path.is_dir():
        raise EvaluateError(f"{path}: is a directory, not a results file; give the .csv or .parquet "
                            "file written by armcosim run --out")
    if path.is_file() and path.stat().st_size == 0:
        raise EvaluateError(f"{path}: empty file, not a results file (CSV with a 'time' column, or Parquet)")
    try:
        results = read_results(path)
    except CosimError as err:
        raise EvaluateError(str(err).splitlines()[0]) from None
    except UnicodeDecodeError:
        raise EvaluateError(f"{path}: binary data, neither a results CSV nor Parquet; give the file "
                            "written by armcosim run --out") from None
    except (OSError, ValueError) as err:       # e.g. a damaged Parquet file
        text = str(err).strip().splitlines()
        raise EvaluateError(f"{path}: unreadable results file ({text[0] if text else type(err).__name__})") from None
    results.path = path
    return results


def _components(columns) -> str:
    comps = sorted({c.split(".", 1)[0] for c in columns if "." in c})
    return ", ".join(comps) if comps else "none"


def _check_columns(cols, columns, detector, truth, origin):
    problems = []
    if f"{truth}.fault_active[1]" not in cols:
        problems.append(f"no column '{truth}.fault_active[1]' (the fault truth: record the sensors "
                        f"block's outputs, or name its component with --truth)")
    missing = [f"{detector}.{v}" for v in ("alarm", "sensor") if f"{detector}.{v}" not in cols]
    if missing:
        problems.append(f"no column {missing[0]!r} (the detector's verdict: record it, or name the "
                        "detector's component with --detector)")
    if problems:
        raise EvaluateError(f"{origin}: " + "; ".join(problems) + f"; components in the file: "
                            f"{_components(columns)}")
    more = [f"{truth}.fault_active[{i}]" for i in range(2, N_CHANNELS + 1)
            if f"{truth}.fault_active[{i}]" not in cols]
    if more:
        raise EvaluateError(f"{origin}: no column {more[0]!r}; record all six fault_active[1..6] of {truth!r}")


def reference_columns(columns, truth: str = "sensors", reference: str | None = None) -> str | None:
    """The component whose ``q[1..2], dq[1..2], ddq[1..2]`` the record holds (see the module docstring)."""
    cols = set(columns)
    for comp in ([reference] if reference else [truth, "plant"]):
        if all(f"{comp}.{s}" in cols for s in CHANNELS):
            return comp
    return None


#: The last rows :func:`columns_at` found to be one stretch (a read-only array cannot have changed since).
_STRETCH: list = [None]


def _is_stretch(rows) -> bool:
    """Whether ``rows`` (intp) are consecutive and increasing."""
    if rows is _STRETCH[0]:
        return True
    if not (rows.size and rows[-1] - rows[0] == rows.size - 1 and np.all(rows[1:] > rows[:-1])):
        return False
    if not rows.flags.writeable and rows.flags.owndata:
        _STRETCH[0] = rows
    return True


def columns_at(results, names, rows) -> np.ndarray:
    """``(len(rows), len(names))`` float array of the columns ``names`` at ``rows``.

    One slice or fancy index into the raw array of a :class:`cosim.observers.Results`
    (its ``data`` and ``column_numbers``): a read-only view when the rows and the columns are
    each a contiguous stretch; column by column for any other results object.
    """
    data, numbers = getattr(results, "data", None), getattr(results, "column_numbers", None)
    if isinstance(data, np.ndarray) and data.ndim == 2 and callable(numbers):
        try:
            cols = numbers(names)
        except KeyError:
            cols = None
        if cols is not None:
            rows = np.asarray(rows, dtype=np.intp)
            if _is_stretch(rows):
                block = data[rows[0]:rows[-1] + 1]            # a contiguous stretch of rows: a slice
                if cols and cols == list(range(cols[0], cols[0] + len(cols))):
                    view = block[:, cols[0]:cols[0] + len(cols)]
                    view.flags.writeable = False
                    return view
                return block[:, cols]
            return data[np.ix_(rows, cols)]
    return np.column_stack([np.asarray(results[n], dtype=float)[rows] for n in names])


@lru_cache(maxsize=64)
def _column_plan(columns: tuple, detector: str, truth: str, reference: str | None, origin: str) -> tuple:
    """What :func:`series_of` reads from a record with these columns (a campaign's records share them).

    Returns ``(ref, has_faulty, at_rows, at_held)``: the reference component (None if the record has
    no ``z``), whether the detector's ``faulty[1..6]`` are recorded, and the columns read at the sample
    rows and at the rows holding the verdict.

    Raises
    ------
    EvaluateError
        Missing columns (naming the option that fixes it).
    """
    cols = set(columns)
    _check_columns(cols, list(columns), detector, truth, origin)
    truth_names = [f"{truth}.fault_active[{i}]" for i in range(1, N_CHANNELS + 1)]
    faulty_names = [f"{detector}.faulty[{i}]" for i in range(1, N_CHANNELS + 1)]
    z_names = [f"{truth}.z[{i}]" for i in range(1, N_CHANNELS + 1)]
    ref = reference_columns(cols, truth, reference) if all(n in cols for n in z_names) else None
    has_faulty = all(n in cols for n in faulty_names)
    if reference and not reference_columns(cols, truth, reference):
        raise EvaluateError(f"{origin}: --reference {reference}: the record has no columns "
                            f"{reference}.q[1..2], dq[1..2], ddq[1..2]")
    at_rows = truth_names + (z_names + [f"{ref}.{s}" for s in CHANNELS] if ref else [])
    at_held = [f"{detector}.sensor", f"{detector}.alarm"] + (faulty_names if has_faulty else [])
    return ref, has_faulty, tuple(at_rows), tuple(at_held)


def _booleans(values: np.ndarray, names, t: np.ndarray, origin: str) -> None:
    """Refuse a Boolean column (fault truth, alarm, faulty set) holding anything but 0 or 1:
    thresholded, a NaN would read as false and a 2 as true without a word."""
    bad = np.argwhere((values != 0) & (values != 1))
    if bad.size:
        r, c = bad[0]
        raise EvaluateError(f"{origin}: {names[c]} = {values[r, c]:g} at t = {t[r]:g} s is not a Boolean "
                            "(0 or 1)")


def series_of(results, detector: str = "fdi", truth: str = "sensors", ts: float = SAMPLE_PERIOD,
              reference: str | None = None, rows=None) -> tuple[Series, str]:
    """The :class:`Series` of a results object, and the reference component used ('' if none).

    ``rows`` are the record's :func:`lap_rows` if the caller has them already.

    Raises
    ------
    EvaluateError
        Missing columns (naming the option that fixes it), no samples, a
        ``sensor`` value outside 0..6, or a Boolean column that is not 0 or 1.
    """
    origin = str(getattr(results, "path", "results"))
    ref, has_faulty, at_rows, at_held = _column_plan(tuple(results.columns), detector, truth, reference, origin)
    rows = lap_rows(results.time, ts) if rows is None else np.asarray(rows, dtype=int)
    if rows.size == 0:
        raise EvaluateError(f"{origin}: no rows at the sample instants k * {ts:g} s before the end of the record")
    held = held_rows(results.time, rows, ts)
    t = np.asarray(results.time, dtype=float)[rows]
    # the measured columns at the sample rows, the verdict at the rows holding it
    measured, verdict = columns_at(results, at_rows, rows), columns_at(results, at_held, held)
    bad = np.flatnonzero(~np.isin(verdict[:, 0], np.arange(N_CHANNELS + 1)))
    if bad.size:
        raise EvaluateError(f"{origin}: {detector}.sensor = {verdict[bad[0], 0]:g} at t = {t[bad[0]]:g} s "
                            f"is not a channel 0..{N_CHANNELS}")
    sensor = verdict[:, 0].astype(int)
    n = N_CHANNELS
    _booleans(measured[:, :n], at_rows[:n], t, origin)
    _booleans(verdict[:, 1:], at_held[1:], t, origin)
    series = Series(t=t, truth=measured[:, :n] > 0.5, alarm=verdict[:, 1] > 0.5, sensor=sensor,
                    faulty=verdict[:, 2:] > 0.5 if has_faulty else None,
                    z=measured[:, n:2 * n] if ref else None, reference=measured[:, 2 * n:] if ref else None)
    return series, ref or ""


def evaluate(results, detector: str = "fdi", *, truth: str = "sensors", ts: float | None = None,
             rules: Rules | None = None, sigma=None, reference: str | None = None, lags=None,
             rows=None) -> Metrics:
    """Detection metrics of one run.

    Parameters
    ----------
    results : results object or path
        Anything with ``time``, ``columns`` and ``results[name]`` (the master's
        results), or the path of a results CSV or Parquet file.
    detector : str
        Component name of the detector (its ``alarm``, ``sensor`` and, if
        present, ``faulty[1..6]`` are read).
    truth : str
        Component name of the sensors (its ``fault_active[1..6]`` are the
        truth, its ``z[1..6]`` the measurements).
    ts : float, optional
        Sample period of the detector (s); default ``rules.ts`` (10 ms).
    rules : Rules, optional
        Start-up window, sustained-alarm length, post-fault window, visibility
        threshold (defaults: the module's constants).
    sigma : sequence of 6 floats, optional
        Noise std per channel for the visibility rule (default: estimated).
    reference : str, optional
        Component holding the fault-free ``q, dq, ddq`` (default: the sensors'
        inputs if recorded, else ``plant``).
    lags : sequence of 6 ints, optional
        Lag (samples, 0..MAX_LAG) of the reference behind each channel, e.g. fitted once on a
        fault-free run (:func:`best_lags`); default: fitted on this run's fault-free samples.
    rows : array of int, optional
        The record's sample rows, :func:`lap_rows` of its time at ``ts``, when the caller has
        them already (a campaign worker reads more from the same record); default: found here.

    Returns
    -------
    Metrics

    Raises
    ------
    EvaluateError
        Missing or unreadable file, missing columns, or a ``sensor`` value outside 0..6.
    """
    if isinstance(results, (str, Path)):
        results = read(results)
    rules = rules or Rules()
    if ts is not None:
        rules = Rules(**dict(asdict(rules), ts=ts))
    if sigma is not None:
        sigma = [float(s) for s in sigma]
        if len(sigma) != N_CHANNELS or not all(math.isfinite(s) and s > 0 for s in sigma):
            raise EvaluateError(f"evaluate: --sigma needs {N_CHANNELS} positive noise stds, got {sigma}")
    if lags is not None:
        lags = list(lags)
        if len(lags) != N_CHANNELS or not all(int(v) == v and 0 <= v <= MAX_LAG for v in lags):
            raise EvaluateError(f"evaluate: lags needs {N_CHANNELS} whole numbers of samples in 0..{MAX_LAG}, "
                                f"got {lags}")
    series, ref = series_of(results, detector, truth, rules.ts, reference, rows)
    return compute(series, detector, rules, sigma=sigma, reference=ref, lags=lags)


# ---------------------------------------------------------------- CLI
def register(subparsers) -> None:
    """Add ``evaluate RESULTS [--detector fdi] [--truth sensors] ...``."""
    p = subparsers.add_parser(
        "evaluate", help="detection, false-alarm and isolation rates, confusion matrix and delays of a "
                         "recorded FDI run",
        description="Metrics of a recorded FDI run (CSV or Parquet from armcosim run --out): false alarms "
                    "in the start-up, nominal and post-fault windows, detection and isolation per faulty "
                    "channel and over visible samples, delays to a sustained alarm. Definitions: "
                    "docs/FDI.md.")
    p.add_argument("results", metavar="RESULTS.csv|RESULTS.parquet",
                   help="a record of an FDI run: armcosim run SCENARIO --out FILE (CSV or Parquet)")
    p.add_argument("--detector", default="fdi", help="detector component (default fdi)")
    p.add_argument("--truth", default="sensors", help="sensors component carrying fault_active (default sensors)")
    p.add_argument("--reference", default=None, metavar="COMPONENT",
                   help="component with the fault-free q, dq, ddq (default: the sensors' inputs if recorded, "
                        "else plant)")
    p.add_argument("--startup", type=float, default=STARTUP, help=f"start-up window, s (default {STARTUP})")
    p.add_argument("--sustain", type=int, default=SUSTAIN,
                   help=f"consecutive alarmed samples of a sustained alarm (default {SUSTAIN})")
    p.add_argument("--post-window", type=float, default=POST_WINDOW,
                   help=f"post-fault window after each t_off, s (default {POST_WINDOW})")
    p.add_argument("--visible-k", type=float, default=VISIBLE_K,
                   help=f"visibility threshold, noise stds (default {VISIBLE_K:g})")
    p.add_argument("--settle", type=float, default=SETTLE,
                   help=f"several-faulty-channel figures count from this long after onset, s (default {SETTLE:g})")
    p.add_argument("--sigma", default=None, metavar="S1,...,S6",
                   help="noise std of each channel (default: estimated from the fault-free samples)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON instead of the table")
    p.set_defaults(func=_main)


def _main(args) -> int:
    sigma = None
    if args.sigma is not None:
        try:
            sigma = [float(s) for s in args.sigma.split(",")]
        except ValueError:
            raise EvaluateError(f"evaluate: --sigma {args.sigma!r}: expected {N_CHANNELS} comma-separated "
                                "numbers") from None
    rules = Rules(startup=args.startup, sustain=args.sustain, post_window=args.post_window,
                  visible_k=args.visible_k, settle=args.settle)
    metrics = evaluate(args.results, args.detector, truth=args.truth, rules=rules, sigma=sigma,
                       reference=args.reference)
    print(json.dumps(metrics.to_dict(), indent=1) if args.json else metrics.table())
    return 0
