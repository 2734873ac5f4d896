"""Figures of a campaign (matplotlib, Agg): ROC, detection/isolation against size, per channel, delays.

Single faults after start-up only (the start-up and two-fault runs are in the
summary tables). Rows are detectors (and master algorithms where they are
panels), columns fault kinds; in line plots the Gauss-Seidel master is drawn
solid, Jacobi dashed. The per-channel bias panels carry the detectability
floor of :mod:`models.detectability` (a vertical tick per channel, its
colour), so a curve far right of its tick is a weak detector and a curve
near it a physical limit; the drift panels of the delay distributions carry
the drift floor (a dotted line per rate). The ROC threshold sweep is explained in
:mod:`workflows.campaign.sweep`.
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from workflows.campaign.sweep import Samples, rates_at, sweep_thresholds

#: Lower end of the logarithmic false-alarm axis.
FAR_FLOOR = 1e-4
#: Line style of each master algorithm.
STYLE = {"gauss-seidel": "-", "jacobi": "--"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _axes(plt, nrows, ncols, w=3.6, h=3.0):
    fig, ax = plt.subplots(nrows, ncols, figsize=(w * ncols + 0.6, h * nrows + 0.6), squeeze=False)
    return fig, ax


def _rate_axis(axis, title: str, xlabel: str, ylabel: str, legend_size: int = 6, loc: str | None = "best") -> None:
    """The common dressing of a panel whose y axis is a rate in [0, 1] (``loc`` None: no legend)."""
    axis.set_ylim(-0.02, 1.02)
    axis.set_title(title, fontsize=9)
    axis.set_xlabel(xlabel)
    axis.set_ylabel(ylabel)
    axis.grid(True, alpha=0.3)
    if loc is not None and axis.get_legend_handles_labels()[0]:
        axis.legend(fontsize=legend_size, loc=loc)


def _title(fig, text: str, fontsize: int = 10) -> float:
    """The figure's title, wrapped to its width (a campaign of one detector, kind and master
    draws a single narrow panel); returns the share of the figure's height it takes
    (``tight_layout`` leaves that room by itself, a figure legend below it needs to know)."""
    chars = max(30, int(fig.get_figwidth() * 72 / (0.55 * fontsize)))
    lines = textwrap.wrap(text, chars)
    fig.suptitle("\n".join(lines), fontsize=fontsize, y=0.995, va="top")
    return len(lines) * 1.3 * fontsize / 72 / fig.get_figheight()


def _save(fig, path: Path, top: float = 1.0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout(rect=(0, 0, 1, top))
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path


def _size_ticks(axis, sizes) -> None:
    """Logarithmic size axis labelled with the campaign's sizes."""
    sizes = sorted({float(s) for s in sizes if s > 0})
    axis.set_xscale("log")
    if sizes:
        axis.set_xticks(sizes)
        axis.set_xticklabels([f"{s:g}" for s in sizes])
        axis.minorticks_off()


def _late_single(r) -> bool:
    return r["status"] == "ok" and not r.get("sensor2") and r.get("onset", "after start-up") == "after start-up"


def _ok_rows(runs, **where):
    return {i for i, r in enumerate(runs) if _late_single(r) and all(r[k] == v for k, v in where.items())}


def _panels(runs):
    dets = sorted({r["detector"] for r in runs})
    algs = [a for a in STYLE if any(r.get("algorithm", "gauss-seidel") == a for r in runs)]
    return dets, algs


def _kind_grid(plt, runs):
    """One row per detector x algorithm, one column per fault kind of the late single faults:
    ``(fig, ax, pairs, kinds)``."""
    dets, algs = _panels(runs)
    kinds = sorted({r["kind"] for r in runs if _late_single(r)})
    pairs = [(d, a) for d in dets for a in algs]
    fig, ax = _axes(plt, len(pairs), max(1, len(kinds)))
    return fig, ax, pairs, kinds


def _sizes(runs, det, alg, kind):
    """``(label, rows)`` per fault size of ``kind`` with finished runs of ``det`` under ``alg``."""
    for size in sorted({r["size_noise"] for r in runs if r["kind"] == kind}):
        rows = _ok_rows(runs, detector=det, algorithm=alg, kind=kind, size_noise=size)
        if rows:
            yield ("stuck" if kind == "stuck" else f"{size:g} sigma"), rows


def roc(path: Path, runs: list, samples: Samples) -> Path:
    """ROC curves: detection against false-alarm rate, one curve per fault size; rows detector x algorithm."""
    plt = _plt()
    fig, ax, pairs, kinds = _kind_grid(plt, runs)
    for row, (det, alg) in enumerate(pairs):
        thr = sweep_thresholds(samples.T[samples.of(_ok_rows(runs, detector=det, algorithm=alg))])
        for b, kind in enumerate(kinds):
            axis = ax[row][b]
            for label, rows in _sizes(runs, det, alg, kind):
                free, faulty = samples.T[samples.free(rows)], samples.T[samples.of(rows) & (samples.truth > 0)]
                far, hit = rates_at(free, faulty, thr)
                line, = axis.plot(np.maximum(far, FAR_FLOOR), hit, label=label)
                limit = runs[next(iter(rows))]["T_limit"]
                f0, d0 = rates_at(free, faulty, [limit])
                axis.plot(max(f0[0], FAR_FLOOR), d0[0], "o", color=line.get_color(), ms=4)
            axis.set_xscale("log")
            axis.set_xlim(FAR_FLOOR, 1.05)
            _rate_axis(axis, f"{det} ({alg}), {kind}", "false-alarm rate per sample", "detection rate", 7,
                       "lower right")
    _title(fig, "ROC, faults after start-up (threshold swept; dot: the detector's own T_limit; false-alarm rates "
                f"after start-up, below {FAR_FLOOR:g} drawn at {FAR_FLOOR:g})")
    return _save(fig, path)


def vs_size(path: Path, coarse: list, far: float) -> Path:
    """Detection and isolation against fault size (noise stds): nominal threshold and fixed FAR."""
    plt = _plt()
    coarse = [r for r in coarse if r["onset"] == "after start-up"]
    dets = sorted({r["detector"] for r in coarse})
    fig, ax = _axes(plt, 2, max(1, len(dets)))
    colours = {}
    for b, det in enumerate(dets):
        for kind in sorted({r["kind"] for r in coarse if r["kind"] != "stuck"}):
            for alg, style in STYLE.items():
                rows = sorted((r for r in coarse if r["detector"] == det and r["kind"] == kind
                               and r["algorithm"] == alg), key=lambda r: r["size_noise"])
                if not rows:
                    continue
                x = [r["size_noise"] for r in rows]
                for a, name in enumerate(("detection_rate", "isolation_accuracy")):
                    line, = ax[a][b].plot(x, [r[name] for r in rows], "o" + style, ms=3, color=colours.get(kind),
                                          label=f"{kind} ({alg})")
                    colours[kind] = line.get_color()
                if alg == "gauss-seidel":
                    ax[0][b].plot(x, [r["detection_at_far"] for r in rows], ":", color=colours[kind], lw=1,
                                  label=f"{kind}, FAR {far:g}")
        for a, what in enumerate(("detection rate", "isolation accuracy")):
            axis = ax[a][b]
            _size_ticks(axis, [r["size_noise"] for r in coarse])
            _rate_axis(axis, f"{det}: {what}", "fault size (noise std units)", what)
    _title(fig, "faults after start-up; solid: Gauss-Seidel, dashed: Jacobi; dotted: threshold at a fixed "
                "false-alarm rate")
    return _save(fig, path)


def _floor_ticks(axis, floor: dict, det: str, colour_of: dict, scale: dict) -> list:
    """The detectability floor of each channel: a short vertical tick near the bottom of the panel,
    staggered by channel; returns the floor values drawn (for the axis range)."""
    f = floor.get(det)
    if not f:
        return []
    drawn = []
    for c, value in enumerate(f["bias_noise"], start=1):
        if c in colour_of:
            v = value * scale.get(c, 1.0)
            axis.plot([v, v], [0.02 + 0.035 * (c - 1), 0.05 + 0.035 * (c - 1)], color=colour_of[c], lw=2.5)
            drawn.append(v)
    axis.plot([], [], "|", color="0.3", ms=10, mew=2.5,
              label=f"floor ({f['window']} samples, {f['power']:g} at {f['alpha']:g})")
    return drawn


def by_sensor(path: Path, fine: list, x: str = "size_noise", floor: dict | None = None,
              signal_scale: dict | None = None) -> Path:
    """Detection rate against fault size per faulty channel (faults after start-up).

    ``x`` is ``"size_noise"`` (noise-std units) or ``"size_signal"`` (the
    added deviation in units of the channel's fault-free signal std).
    ``floor`` (``floor.json``) adds each channel's detectability floor to the
    bias panels; ``signal_scale[det][c]`` converts it to signal stds.
    """
    plt = _plt()
    fine = [r for r in fine if r["onset"] == "after start-up"]
    dets = sorted({r["detector"] for r in fine})
    kinds = sorted({r["kind"] for r in fine if r["kind"] != "stuck"}) or ["stuck"]
    fig, ax = _axes(plt, len(dets), len(kinds))
    for a, det in enumerate(dets):
        for b, kind in enumerate(kinds):
            axis = ax[a][b]
            colour_of = {}
            for sensor in sorted({r["sensor"] for r in fine}):
                for alg, style in STYLE.items():
                    rows = sorted((r for r in fine if r["detector"] == det and r["kind"] == kind
                                   and r["sensor"] == sensor and r["algorithm"] == alg),
                                  key=lambda r: r["size_noise"])
                    if rows:
                        line, = axis.plot([r[x] for r in rows], [r["detection_rate"] for r in rows], "o" + style,
                                          ms=3, color=colour_of.get(sensor),
                                          label=None if sensor in colour_of else f"z[{sensor}]")
                        colour_of[sensor] = line.get_color()
            drawn = []
            if kind == "bias" and floor:
                drawn = _floor_ticks(axis, floor, det, colour_of,
                                     (signal_scale or {}).get(det, {}) if x == "size_signal" else {})
            if kind != "stuck" and x == "size_noise":
                _size_ticks(axis, [r["size_noise"] for r in fine])
            elif kind != "stuck":
                axis.set_xscale("log")
            if drawn:
                values = [r[x] for r in fine if r["kind"] == kind and np.isfinite(r[x]) and r[x] > 0] + drawn
                axis.set_xlim(min(values) / 1.3, max(values) * 1.3)
            _rate_axis(axis, f"{det}, {kind}",
                       "fault size (noise std units)" if x == "size_noise" else
                       "fault size (signal std units" + (", after 1 s)" if kind == "drift" else ")"),
                       "detection rate", loc=None)
    handles, labels = {}, {}
    for axis in ax.ravel():                               # one legend for the figure, off the data
        for h, lab in zip(*axis.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    title = _title(fig, "detection per faulty channel, faults after start-up (solid: Gauss-Seidel, dashed: Jacobi; "
                        "ticks: the detectability floor of a bias)")
    top = 1.0
    if handles:                                           # below the title, in as many rows as the width needs
        rows = -(-len(handles) // max(1, int(fig.get_figwidth() / 0.9)))
        fig.legend(list(handles.values()), list(handles), loc="upper center", fontsize=8, frameon=False,
                   ncol=-(-len(handles) // rows), bbox_to_anchor=(0.5, 1 - title))
        top -= rows * 1.4 * 8 / 72 / fig.get_figheight()  # (tight_layout leaves room for the title itself)
    return _save(fig, path, top=top)


def drift_floor_ms(drift_floor: dict, det: str, size: float, sensors) -> float | None:
    """The drift floor (``drift_floor.json``) of ``det``'s system at rate ``size``, median over
    ``sensors`` (1-based channels), in ms; None where there is none."""
    f = (drift_floor or {}).get(det, {}).get(f"{size:g}")
    values = [f["delay"][s - 1] for s in sorted(set(sensors)) if f and f["delay"][s - 1] is not None]
    return 1000 * float(np.median(values)) if values else None


def delays(path: Path, runs: list, drift_floor: dict | None = None) -> Path:
    """Distribution of detection delays: share of runs detected within a delay (missed never are).
    On the drift panels a dotted line per rate marks its drift floor (``drift_floor``, median over
    the channels): no test at that false-alarm rate detects half the runs before it."""
    plt = _plt()
    fig, ax, pairs, kinds = _kind_grid(plt, runs)
    for row, (det, alg) in enumerate(pairs):
        for b, kind in enumerate(kinds):
            axis = ax[row][b]
            marked = False
            for label, rows in _sizes(runs, det, alg, kind):
                rs = [runs[i] for i in rows]
                d = np.sort([r["delay"] for r in rs if r["delay"] is not None and np.isfinite(r["delay"])])
                y = np.arange(1, d.size + 1) / len(rs)
                line, = axis.step(np.concatenate([[0.0], 1000 * d]), np.concatenate([[0.0], y]), where="post",
                                  label=f"{label} ({100 * d.size / len(rs):.0f} % detected)")
                floor = (drift_floor_ms(drift_floor, det, rs[0]["size_noise"], [r["sensor"] for r in rs])
                         if kind == "drift" else None)
                if floor is not None:
                    axis.axvline(floor, color=line.get_color(), ls=":", lw=1.2,
                                 label=None if marked else "dotted: the drift floor (any test, half the runs)")
                    marked = True
            _rate_axis(axis, f"{det} ({alg}), {kind}", "delay to a sustained alarm (ms)",
                       "share of runs detected within", loc="lower right")
    return _save(fig, path)


def _signal_scale(runs: list) -> dict:
    """Per detector and channel: signal-std units per noise-std unit of a bias (size_signal / size_noise)."""
    out = {}
    for r in runs:
        if r["status"] == "ok" and r["kind"] == "bias" and r["size_noise"] > 0 and not r.get("sensor2"):
            out.setdefault(r["detector"], {})[r["sensor"]] = r["size_signal"] / r["size_noise"]
    return out


def draw(fig_dir, runs: list, samples: Samples, coarse: list, fine: list, far: float, floor: dict,
         drift_floor: dict | None = None) -> dict:
    """Every campaign figure into ``fig_dir``; returns name -> path."""
    fig_dir = Path(fig_dir)
    return {"roc": roc(fig_dir / "roc.png", runs, samples),
            "vs_size": vs_size(fig_dir / "vs_size.png", coarse, far),
            "by_sensor": by_sensor(fig_dir / "by_sensor.png", fine, floor=floor),
            "by_sensor_signal": by_sensor(fig_dir / "by_sensor_signal.png", fine, x="size_signal", floor=floor,
                                          signal_scale=_signal_scale(runs)),
            "delays": delays(fig_dir / "delays.png", runs, drift_floor)}
