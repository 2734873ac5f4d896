"""The grid of a Monte Carlo FDI campaign: which runs, how each is keyed, what it sets.

A run is one point of ``seeds x sensors x kinds x sizes x detectors``. It is
the detector's scenario (:data:`DETECTORS`) with every fault slot switched off
except slot 1, which carries the run's fault from ``t_on`` to ``t_off``
(default: to the end of the run), and with ``sensors.seed`` set to the run's
seed.

Fault sizes
-----------
Sizes are given in units of the faulty channel's noise std ``sigma[k]`` (the
start value of ``sensors.sigma[k]`` in the scenario, after ``Grid.sets``):

===========  ==================================================================
bias         ``fault[1].size = n * sigma[k]``
drift        ``fault[1].size = n * sigma[k]`` per second (``n`` noise stds after 1 s)
gain         ``fault[1].size = n * sigma[k] / rms[k]``, ``rms[k]`` the RMS of the
             channel on a fault-free lap, so the added error has RMS ``n * sigma[k]``
stuck        the size has no effect: one run per (seed, sensor, detector), size 0
===========  ==================================================================

The same size is also reported in units of the channel's *signal* std
(``std[k]`` of the channel on a fault-free lap; SYSTEM.md section 3): the
added deviation (for a drift: after 1 s) over ``std[k]``. ``rms[k]`` and
``std[k]`` come from one fault-free lap (6.28 s, or the run length if
longer) of the detector's system with noise seed 1, sampled from ``skip``
on (:func:`workflows.campaign_worker.reference_lap`); the campaign writes
them to ``OUT/reference.json``.

Keys
----
A run's key is a hash of everything that determines its result: the
detector, the system it runs (hash of the exported ``.ssp``), every value it
sets, the run length and the evaluation window. A stored record is reused
only if its key matches, so changing an FMU, a parameter set, a size or the
stop time recomputes exactly the runs it affects.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field

# One lap, the start-up cut, the sensors' channels and fault slots: the same as the
# detector fitting uses, so campaign metrics and fitted limits see the same window.
from workflows.fit_fdi import CHANNELS, LAP, N_SLOTS, SKIP  # noqa: F401  (re-exported)

#: Fault kind names -> the sensors block's ``fault[i].kind``.
KINDS = {"bias": 1, "drift": 2, "stuck": 3, "gain": 4}
#: Detector name -> the shipped scenario that has it in the ``fdi`` slot.
DETECTORS = {"fdi_pca": "fdi_paper", "fdi_model": "fdi_model"}
#: ``t_off`` meaning "never" (the sensors block's default).
T_OFF_NEVER = 1e30


class CampaignError(ValueError):
    """A user mistake in a campaign's grid or options; the message says which and how to fix it."""


@dataclass(frozen=True)
class Grid:
    """What a campaign runs.

    Parameters
    ----------
    seeds : sequence of int
        Noise seeds (``sensors.seed``).
    sensors : sequence of int
        Faulty channels 1..6.
    kinds : sequence of str
        Fault kinds, names of :data:`KINDS`.
    sizes : sequence of float
        Fault sizes in noise-std units (see the module docstring).
    detectors : sequence of str
        Names of :data:`DETECTORS`.
    stop_time : float
        Run length (s).
    t_on : float, optional
        Fault onset (s); default the middle of the evaluated window.
    t_off : float, optional
        Fault end (s); default never (to the end of the run).
    skip : float
        Samples before this time (s) are left out of the metrics.
    sets : sequence of (str, value)
        Extra ``component.variable = value`` applied to every run.
    """

    seeds: tuple = (1,)
    sensors: tuple = (1, 2, 3, 4, 5, 6)
    kinds: tuple = ("bias",)
    sizes: tuple = (2.0, 5.0, 10.0, 20.0)
    detectors: tuple = ("fdi_pca", "fdi_model")
    stop_time: float = LAP
    t_on: float | None = None
    t_off: float | None = None
    skip: float = SKIP
    sets: tuple = field(default_factory=tuple)

    def __post_init__(self):
        fix = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        fix("seeds", tuple(int(s) for s in self.seeds))
        fix("sensors", tuple(int(s) for s in self.sensors))
        fix("kinds", tuple(str(k) for k in self.kinds))
        fix("sizes", tuple(float(s) for s in self.sizes))
        fix("detectors", tuple(str(d) for d in self.detectors))
        fix("sets", tuple((str(t), v) for t, v in (self.sets.items() if isinstance(self.sets, dict)
                                                   else self.sets)))
        fix("stop_time", float(self.stop_time))
        fix("skip", float(self.skip))
        if self.t_on is None:
            fix("t_on", round((self.skip + self.stop_time) / 2, 2))
        fix("t_on", float(self.t_on))
        self._check()

    def _check(self):
        for name in ("seeds", "sensors", "kinds", "sizes", "detectors"):
            if not getattr(self, name):
                raise CampaignError(f"campaign: the grid has no {name}; give at least one")
        bad = [s for s in self.sensors if not 1 <= s <= CHANNELS]
        if bad:
            raise CampaignError(f"campaign: sensor {bad[0]} is not a channel; choose among 1..{CHANNELS}")
        bad = [k for k in self.kinds if k not in KINDS]
        if bad:
            raise CampaignError(f"campaign: unknown fault kind {bad[0]!r}; choose among {', '.join(KINDS)}")
        bad = [d for d in self.detectors if d not in DETECTORS]
        if bad:
            raise CampaignError(f"campaign: unknown detector {bad[0]!r}; choose among {', '.join(DETECTORS)}")
        bad = [s for s in self.sizes if not (math.isfinite(s) and s > 0)]
        if bad:
            raise CampaignError(f"campaign: fault size {bad[0]:g} must be a positive number of noise stds")
        if not self.stop_time > 0:
            raise CampaignError(f"campaign: --stop-time {self.stop_time:g} must be positive")
        if not 0 <= self.skip < self.stop_time:
            raise CampaignError(f"campaign: --skip {self.skip:g} must lie in [0, stop time "
                                f"{self.stop_time:g}) s")
        if not self.skip < self.t_on < self.stop_time:
            raise CampaignError(f"campaign: --t-on {self.t_on:g} must lie inside the evaluated window "
                                f"({self.skip:g}, {self.stop_time:g}) s so that the run has fault-free "
                                "and faulty samples; change --t-on, --skip or --stop-time")
        if self.t_off is not None and not self.t_off > self.t_on:
            raise CampaignError(f"campaign: --t-off {self.t_off:g} must come after --t-on {self.t_on:g}")

    def points(self) -> list["RunPoint"]:
        """Every run of the grid, detector-major (stuck faults once per seed and sensor)."""
        out = []
        for det in self.detectors:
            for kind in self.kinds:
                sizes = (0.0,) if kind == "stuck" else self.sizes
                for sensor in self.sensors:
                    for size in sizes:
                        for seed in self.seeds:
                            out.append(RunPoint(det, sensor, kind, size, seed))
        return out


@dataclass(frozen=True)
class RunPoint:
    """One run's grid coordinates (size in noise-std units; 0 for stuck)."""

    detector: str
    sensor: int
    kind: str
    size: float
    seed: int


def fault_size(point: RunPoint, sigma: float, rms: float, std: float) -> tuple[float, float]:
    """The sensors block's ``fault[1].size`` and the size in signal-std units.

    Parameters
    ----------
    point : RunPoint
    sigma, rms, std : float
        Noise std, fault-free RMS and fault-free std of the faulty channel.

    Returns
    -------
    (float, float)
        ``(fault[1].size, size in signal stds)``; NaN signal size for stuck.
    """
    deviation = point.size * sigma
    if point.kind == "stuck":
        return 0.0, float("nan")
    if point.kind == "gain":
        return (deviation / rms if rms > 0 else float("inf")), deviation / std
    return deviation, deviation / std


def run_sets(grid: Grid, point: RunPoint, size_abs: float) -> list[tuple[str, object]]:
    """The ``set`` calls that turn the detector's base system into this run."""
    sets = [(f"sensors.fault[{i}].sensor", 0) for i in range(2, N_SLOTS + 1)]
    sets += [("sensors.fault[1].sensor", point.sensor), ("sensors.fault[1].kind", KINDS[point.kind]),
             ("sensors.fault[1].size", float(size_abs)), ("sensors.fault[1].t_on", grid.t_on),
             ("sensors.fault[1].t_off", T_OFF_NEVER if grid.t_off is None else float(grid.t_off)),
             ("sensors.seed", point.seed)]
    return sets


def run_key(system_hash: str, point: RunPoint, sets, grid: Grid) -> str:
    """Hash of everything that determines a run's record (see the module docstring)."""
    payload = {"system": system_hash, "detector": point.detector, "sets": [[t, v] for t, v in sets],
               "stop_time": grid.stop_time, "skip": grid.skip,
               "coords": [point.sensor, point.kind, point.size, point.seed]}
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
