"""The grid of a Monte Carlo FDI campaign: which runs, how each is keyed, what it sets.

A run is one point of ``detectors x algorithms x onsets x faults x seeds``,
where the faults are

* **single**: every channel of ``sensors`` x ``kinds`` x ``sizes`` (a stuck
  sensor has no size: one run per channel);
* **pairs**: two channels faulty at once, each pair of ``pairs`` x
  ``pair_kinds`` x ``pair_sizes`` (both channels get the same kind and the
  same size in their own noise-std units).

The run is the detector's scenario (:data:`DETECTORS`) with every fault slot
switched off except slot 1 (and slot 2 for a pair), which carry the run's
fault from the onset ``t_on`` for ``duration`` s (default 1.5 s; ``None``:
to the end of the run), ``sensors.seed`` set to the run's seed, simulated
with the run's master ``algorithm`` (Gauss-Seidel, or Jacobi: what libcosim
and most FMI masters do). An onset before ``skip`` is a fault *during
start-up*; the metrics always cover the whole run, with the start-up window
``t < skip`` reported apart (:mod:`workflows.evaluate`).

Fault sizes
-----------
Sizes are given in units of the faulty channel's noise std ``sigma[k]`` (the
start value of ``sensors.sigma[k]`` in the scenario, after ``Grid.sets``):

===========  ==================================================================
bias         ``fault[i].size = n * sigma[k]``
drift        ``fault[i].size = n * sigma[k]`` per second (``n`` noise stds after 1 s)
gain         ``fault[i].size = n * sigma[k] / rms[k]``, ``rms[k]`` the RMS of the
             channel on a fault-free lap, so the added error has RMS ``n * sigma[k]``
stuck        the size has no effect: one run per (seed, channel, onset, ...), size 0
===========  ==================================================================

The same size is also reported in units of the channel's *signal* std
(``std[k]`` of the channel on a fault-free lap; docs/FDI.md): the
added deviation (for a drift: after 1 s) over ``std[k]``. ``rms[k]`` and
``std[k]`` come from one fault-free lap (6.28 s, or the run length if
longer) of the detector's system with noise seed 1, sampled from ``skip``
on (:func:`workflows.campaign.worker.reference_lap`); the campaign writes
them to ``OUT/reference.json``.

Keys
----
A run's key is a hash of everything that determines its record: the
detector, the system it runs (hash of the exported ``.ssp``), the master
algorithm, every value it sets, the run length, the evaluation rules and
:data:`RECORD_VERSION` (bumped when the metrics change). A stored record is
reused only if its key matches, so changing an FMU, a parameter set, a size
or the stop time recomputes exactly the runs it affects.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from itertools import combinations

from workflows.evaluate import POST_WINDOW, SETTLE, SUSTAIN, VISIBLE_K
# One lap, the start-up cut, the sensors' channels and fault slots: the same as the
# detector fitting uses, so campaign metrics and fitted limits see the same window.
from models.channels import LAP, N_CHANNELS as CHANNELS  # noqa: F401  (re-exported; a count here)
from models.sensors import N_SLOTS  # noqa: F401  (re-exported)
from workflows.errors import CampaignError
from workflows.fit_fdi import SKIP

#: Fault kind names -> the sensors block's ``fault[i].kind``.
KINDS = {"bias": 1, "drift": 2, "stuck": 3, "gain": 4}
#: Detector name -> the shipped scenario that has it in the ``fdi`` slot.
DETECTORS = {"fdi_pca": "fdi_paper", "fdi_model": "fdi_model"}
#: Master algorithms a run may use (:meth:`cosim.api.System.simulate`).
ALGORITHMS = ("gauss-seidel", "jacobi")
#: ``t_off`` meaning "never" (the sensors block's default).
T_OFF_NEVER = 1e30
#: Default fault sizes (noise stds), onsets (s: one during start-up, one after) and duration (s).
SIZES = (3.0, 5.0, 10.0, 20.0)
ONSETS = (0.2, 2.5)
DURATION = 1.5
#: Every pair of channels.
ALL_PAIRS = tuple(combinations(range(1, CHANNELS + 1), 2))
#: Version of the run records (part of every key): bump it when the metrics change.
RECORD_VERSION = 2




@dataclass(frozen=True)
class Grid:
    """What a campaign runs (see the module docstring); the defaults are ``armcosim campaign``'s.

    Parameters
    ----------
    seeds : sequence of int
        Noise seeds (``sensors.seed``).
    sensors : sequence of int
        Channels 1..6 of the single faults (empty: no single faults).
    kinds, sizes : sequence
        Fault kinds (names of :data:`KINDS`) and sizes (noise stds) of the single faults.
    pairs : sequence of (int, int)
        Channel pairs of the two-fault runs (empty: none).
    pair_kinds, pair_sizes : sequence
        Kinds and sizes of the two-fault runs.
    detectors : sequence of str
        Names of :data:`DETECTORS`.
    algorithms : sequence of str
        Master algorithms (:data:`ALGORITHMS`).
    onsets : sequence of float
        Fault onsets ``t_on`` (s); one before ``skip`` is a fault during start-up.
    duration : float or None
        How long each fault lasts (s); None: to the end of the run.
    stop_time : float
        Run length (s).
    skip : float
        End of the start-up window (s).
    sets : sequence of (str, value)
        Extra ``component.variable = value`` applied to every run.
    """

    seeds: tuple = tuple(range(1, 6))
    sensors: tuple = tuple(range(1, CHANNELS + 1))
    kinds: tuple = tuple(KINDS)
    sizes: tuple = SIZES
    pairs: tuple = ALL_PAIRS
    pair_kinds: tuple = ("bias",)
    pair_sizes: tuple = (10.0,)
    detectors: tuple = tuple(DETECTORS)
    algorithms: tuple = ALGORITHMS
    onsets: tuple = ONSETS
    duration: float | None = DURATION
    stop_time: float = LAP
    skip: float = SKIP
    sets: tuple = field(default_factory=tuple)

    def __post_init__(self):
        fix = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        fix("seeds", tuple(int(s) for s in self.seeds))
        fix("sensors", tuple(int(s) for s in self.sensors))
        fix("kinds", tuple(str(k) for k in self.kinds))
        fix("sizes", tuple(float(s) for s in self.sizes))
        fix("pairs", tuple(tuple(int(c) for c in p) for p in self.pairs))
        fix("pair_kinds", tuple(str(k) for k in self.pair_kinds))
        fix("pair_sizes", tuple(float(s) for s in self.pair_sizes))
        fix("detectors", tuple(str(d) for d in self.detectors))
        fix("algorithms", tuple(str(a) for a in self.algorithms))
        fix("onsets", tuple(float(t) for t in self.onsets))
        fix("sets", tuple((str(t), v) for t, v in (self.sets.items() if isinstance(self.sets, dict)
                                                   else self.sets)))
        fix("stop_time", float(self.stop_time))
        fix("skip", float(self.skip))
        if self.duration is not None:
            fix("duration", float(self.duration))
        self._check()

    def _check(self):
        for name in ("seeds", "detectors", "algorithms", "onsets"):
            if not getattr(self, name):
                raise CampaignError(f"campaign: the grid has no {name}; give at least one")
        if not self.sensors and not self.pairs:
            raise CampaignError("campaign: the grid has no faults; give --sensors or --pairs")
        for name in ("kinds", "sizes") if self.sensors else ():
            if not getattr(self, name):
                raise CampaignError(f"campaign: the grid has no {name}; give at least one")
        bad = [s for s in self.sensors + tuple(c for p in self.pairs for c in p) if not 1 <= s <= CHANNELS]
        if bad:
            raise CampaignError(f"campaign: sensor {bad[0]} is not a channel; choose among 1..{CHANNELS}")
        bad = [p for p in self.pairs if len(p) != 2 or p[0] == p[1]]
        if bad:
            raise CampaignError(f"campaign: pair {bad[0]} must name two different channels (e.g. 2+4)")
        bad = [k for k in self.kinds + self.pair_kinds if k not in KINDS]
        if bad:
            raise CampaignError(f"campaign: unknown fault kind {bad[0]!r}; choose among {', '.join(KINDS)}")
        bad = [d for d in self.detectors if d not in DETECTORS]
        if bad:
            raise CampaignError(f"campaign: unknown detector {bad[0]!r}; choose among {', '.join(DETECTORS)}")
        bad = [a for a in self.algorithms if a not in ALGORITHMS]
        if bad:
            raise CampaignError(f"campaign: unknown master algorithm {bad[0]!r}; choose among "
                                f"{', '.join(ALGORITHMS)}")
        bad = [s for s in self.sizes + self.pair_sizes if not (math.isfinite(s) and s > 0)]
        if bad:
            raise CampaignError(f"campaign: fault size {bad[0]:g} must be a positive number of noise stds")
        if not self.stop_time > 0:
            raise CampaignError(f"campaign: --stop-time {self.stop_time:g} must be positive")
        if not 0 <= self.skip < self.stop_time:
            raise CampaignError(f"campaign: --skip {self.skip:g} must lie in [0, stop time "
                                f"{self.stop_time:g}) s")
        bad = [t for t in self.onsets if not 0 <= t < self.stop_time]
        if bad:
            raise CampaignError(f"campaign: --t-on {bad[0]:g} must lie inside the run [0, {self.stop_time:g}) s; "
                                "change --t-on or --stop-time")
        if self.duration is not None and not self.duration > 0:
            raise CampaignError(f"campaign: --duration {self.duration:g} must be positive (0: the fault "
                                "never ends)")

    def faults(self) -> list[tuple[tuple, str, float]]:
        """Every fault of the grid: ``(channels, kind, size)`` (stuck faults with size 0, once)."""
        out = []
        for kind in self.kinds:
            for sensor in self.sensors:
                for size in ((0.0,) if kind == "stuck" else self.sizes):
                    out.append(((sensor,), kind, size))
        for kind in self.pair_kinds:
            for pair in self.pairs:
                for size in ((0.0,) if kind == "stuck" else self.pair_sizes):
                    out.append((pair, kind, size))
        return out

    def points(self) -> list["RunPoint"]:
        """Every run of the grid, detector-major."""
        return [RunPoint(det, channels, kind, size, seed, alg, t_on)
                for det in self.detectors for alg in self.algorithms for t_on in self.onsets
                for channels, kind, size in self.faults() for seed in self.seeds]

    def t_off(self, t_on: float) -> float:
        """End of a fault starting at ``t_on`` (the sensors' ``t_off``)."""
        return T_OFF_NEVER if self.duration is None else t_on + self.duration

    def count_text(self) -> str:
        """How the number of runs comes about, computed (for the CLI, the summary and the README)."""
        singles = sum(1 for ch, _, _ in self.faults() if len(ch) == 1)
        pairs = len(self.faults()) - singles
        parts = []
        if singles:
            sized = [k for k in self.kinds if k != "stuck"]
            parts.append(f"{len(self.sensors)} channels x ({len(sized)} kinds x {len(self.sizes)} sizes"
                         + (" + stuck" if "stuck" in self.kinds else "") + f") = {singles} single faults")
        if pairs:
            parts.append(f"{len(self.pairs)} pairs x {len(self.pair_kinds)} kinds x {len(self.pair_sizes)} "
                         f"sizes = {pairs} two-fault cases")
        return (f"{len(self.detectors)} detectors x {len(self.algorithms)} algorithms x {len(self.onsets)} "
                f"onsets x {singles + pairs} faults ({'; '.join(parts)}) x {len(self.seeds)} seeds = "
                f"{len(self.points())} runs")


@dataclass(frozen=True)
class RunPoint:
    """One run's grid coordinates (size in noise-std units; 0 for stuck)."""

    detector: str
    channels: tuple
    kind: str
    size: float
    seed: int
    algorithm: str = "gauss-seidel"
    t_on: float = ONSETS[-1]

    @property
    def sensor(self) -> int:
        """The (first) faulty channel."""
        return self.channels[0]


def fault_size(point: RunPoint, sigma: float, rms: float, std: float) -> tuple[float, float]:
    """The sensors block's ``fault[i].size`` and the size in signal-std units, for one channel.

    Parameters
    ----------
    point : RunPoint
    sigma, rms, std : float
        Noise std, fault-free RMS and fault-free std of the faulty channel.

    Returns
    -------
    (float, float)
        ``(fault[i].size, size in signal stds)``; NaN signal size for stuck.
    """
    deviation = point.size * sigma
    if point.kind == "stuck":
        return 0.0, float("nan")
    if point.kind == "gain":
        return (deviation / rms if rms > 0 else float("inf")), deviation / std
    return deviation, deviation / std


def run_sets(grid: Grid, point: RunPoint, sizes_abs) -> list[tuple[str, object]]:
    """The ``set`` calls that turn the detector's base system into this run.

    ``sizes_abs`` holds one ``fault[i].size`` per faulty channel (or a single number).
    """
    sizes_abs = [sizes_abs] if isinstance(sizes_abs, (int, float)) else list(sizes_abs)
    n = len(point.channels)
    sets = [(f"sensors.fault[{i}].sensor", 0) for i in range(n + 1, N_SLOTS + 1)]
    for i, (channel, size) in enumerate(zip(point.channels, sizes_abs), start=1):
        sets += [(f"sensors.fault[{i}].sensor", channel), (f"sensors.fault[{i}].kind", KINDS[point.kind]),
                 (f"sensors.fault[{i}].size", float(size)), (f"sensors.fault[{i}].t_on", point.t_on),
                 (f"sensors.fault[{i}].t_off", grid.t_off(point.t_on))]
    return sets + [("sensors.seed", point.seed)]


def run_key(system_hash: str, point: RunPoint, sets, grid: Grid) -> str:
    """Hash of everything that determines a run's record (see the module docstring)."""
    payload = {"system": system_hash, "detector": point.detector, "algorithm": point.algorithm,
               "sets": [[t, v] for t, v in sets], "stop_time": grid.stop_time, "skip": grid.skip,
               "rules": [SUSTAIN, POST_WINDOW, VISIBLE_K, SETTLE], "version": RECORD_VERSION,
               "coords": [list(point.channels), point.kind, point.size, point.seed, point.t_on]}
    text = json.dumps(payload, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def parse_list(text: str, kind, option: str) -> list:
    """``"1,2, 3"`` -> ``[1, 2, 3]`` (``kind`` converts each item); a bad item raises CampaignError."""
    items = [s.strip() for s in str(text).split(",") if s.strip()]
    try:
        return [kind(s) for s in items]
    except ValueError:
        raise CampaignError(f"campaign: {option} {text!r}: expected a comma-separated list of "
                            f"{'numbers' if kind is float else 'integers' if kind is int else 'names'}") from None


def parse_pairs(text: str) -> list[tuple[int, int]]:
    """``"all"`` -> every pair; ``"none"`` or ``""`` -> none; ``"2+4,1+6"`` -> ``[(2, 4), (1, 6)]``."""
    text = str(text).strip().lower()
    if text == "all":
        return list(ALL_PAIRS)
    if text in ("", "none"):
        return []
    out = []
    for item in (s.strip() for s in text.split(",") if s.strip()):
        a, sep, b = item.partition("+")
        try:
            if not sep:
                raise ValueError
            out.append((int(a), int(b)))
        except ValueError:
            raise CampaignError(f"campaign: --pairs {text!r}: expected 'all', 'none' or channel pairs such "
                                "as 2+4,1+6") from None
    return out
