"""Figures of a campaign (matplotlib, Agg): ROC, detection/isolation against size, delays.

See :mod:`workflows.campaign_report` for how the ROC threshold sweep works.
Every figure has one panel per detector (rows) and, where it matters, per
fault kind (columns).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from workflows.campaign_report import Samples, rates_at, sweep_thresholds

#: Lower end of the logarithmic false-alarm axis.
FAR_FLOOR = 1e-4


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _axes(plt, nrows, ncols, w=3.6, h=3.0):
    fig, ax = plt.subplots(nrows, ncols, figsize=(w * ncols + 0.6, h * nrows + 0.6), squeeze=False)
    return fig, ax


def _rate_axis(axis, title: str, xlabel: str, ylabel: str, legend_size: int = 6, loc: str = "best") -> None:
    """The common dressing of a panel whose y axis is a rate in [0, 1]."""
    axis.set_ylim(-0.02, 1.02)
    axis.set_title(title, fontsize=9)
    axis.set_xlabel(xlabel)
    axis.set_ylabel(ylabel)
    axis.grid(True, alpha=0.3)
    axis.legend(fontsize=legend_size, loc=loc)


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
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


def _ok_rows(runs, **where):
    return {i for i, r in enumerate(runs) if r["status"] == "ok" and all(r[k] == v for k, v in where.items())}


def roc(path: Path, runs: list, samples: Samples) -> Path:
    """ROC curves: detection against false-alarm rate, one curve per fault size."""
    plt = _plt()
    dets = sorted({r["detector"] for r in runs})
    kinds = sorted({r["kind"] for r in runs})
    fig, ax = _axes(plt, len(dets), len(kinds))
    for a, det in enumerate(dets):
        thr = sweep_thresholds(samples.T[samples.of(_ok_rows(runs, detector=det))])
        for b, kind in enumerate(kinds):
            axis = ax[a][b]
            for size in sorted({r["size_noise"] for r in runs if r["kind"] == kind}):
                rows = _ok_rows(runs, detector=det, kind=kind, size_noise=size)
                if not rows:
                    continue
                m = samples.of(rows)
                free, faulty = samples.T[m & (samples.truth == 0)], samples.T[m & (samples.truth > 0)]
                far, hit = rates_at(free, faulty, thr)
                label = "stuck" if kind == "stuck" else f"{size:g} sigma"
                line, = axis.plot(np.maximum(far, FAR_FLOOR), hit, label=label)
                limit = runs[next(iter(rows))]["T_limit"]
                f0, d0 = rates_at(free, faulty, [limit])
                axis.plot(max(f0[0], FAR_FLOOR), d0[0], "o", color=line.get_color(), ms=4)
            axis.set_xscale("log")
            axis.set_xlim(FAR_FLOOR, 1.05)
            _rate_axis(axis, f"{det}, {kind}", "false-alarm rate per sample", "detection rate", 7, "lower right")
    fig.suptitle("ROC (threshold swept; dot: the detector's own T_limit; false-alarm rates below "
                 f"{FAR_FLOOR:g} drawn at {FAR_FLOOR:g})", fontsize=10)
    return _save(fig, path)


def vs_size(path: Path, coarse: list, far: float) -> Path:
    """Detection and isolation against fault size (noise stds): nominal alpha and fixed FAR."""
    plt = _plt()
    dets = sorted({r["detector"] for r in coarse})
    fig, ax = _axes(plt, 2, len(dets))
    for b, det in enumerate(dets):
        for kind in sorted({r["kind"] for r in coarse if r["kind"] != "stuck"}):
            rows = sorted((r for r in coarse if r["detector"] == det and r["kind"] == kind),
                          key=lambda r: r["size_noise"])
            x = [r["size_noise"] for r in rows]
            for a, (nominal, fixed) in enumerate((("detection_rate", "detection_at_far"),
                                                  ("isolation_accuracy", "isolation_at_far"))):
                line, = ax[a][b].plot(x, [r[nominal] for r in rows], "o-", label=f"{kind}")
                ax[a][b].plot(x, [r[fixed] for r in rows], "s--", color=line.get_color(), ms=3,
                              label=f"{kind}, FAR {far:g}")
        for a, what in enumerate(("detection rate", "isolation accuracy")):
            axis = ax[a][b]
            _size_ticks(axis, [r["size_noise"] for r in coarse])
            _rate_axis(axis, f"{det}: {what}", "fault size (noise std units)", what)
    fig.suptitle("solid: nominal alpha; dashed: threshold at a fixed false-alarm rate", fontsize=10)
    return _save(fig, path)


def by_sensor(path: Path, fine: list, x: str = "size_noise") -> Path:
    """Detection rate against fault size per faulty channel.

    ``x`` is ``"size_noise"`` (noise-std units) or ``"size_signal"`` (the
    added deviation in units of the channel's fault-free signal std).
    """
    plt = _plt()
    dets = sorted({r["detector"] for r in fine})
    kinds = sorted({r["kind"] for r in fine if r["kind"] != "stuck"}) or ["stuck"]
    fig, ax = _axes(plt, len(dets), len(kinds))
    for a, det in enumerate(dets):
        for b, kind in enumerate(kinds):
            axis = ax[a][b]
            for sensor in sorted({r["sensor"] for r in fine}):
                rows = sorted((r for r in fine if r["detector"] == det and r["kind"] == kind
                               and r["sensor"] == sensor), key=lambda r: r["size_noise"])
                if rows:
                    axis.plot([r[x] for r in rows], [r["detection_rate"] for r in rows], "o-",
                              ms=3, label=f"z[{sensor}]")
            if kind != "stuck" and x == "size_noise":
                _size_ticks(axis, [r["size_noise"] for r in fine])
            elif kind != "stuck":
                axis.set_xscale("log")
            _rate_axis(axis, f"{det}, {kind}",
                       "fault size (noise std units)" if x == "size_noise" else
                       "fault size (signal std units" + (", after 1 s)" if kind == "drift" else ")"),
                       "detection rate")
    return _save(fig, path)


def delays(path: Path, runs: list) -> Path:
    """Distribution of detection delays: share of runs detected within a delay (missed never are)."""
    plt = _plt()
    dets = sorted({r["detector"] for r in runs})
    kinds = sorted({r["kind"] for r in runs})
    fig, ax = _axes(plt, len(dets), len(kinds))
    for a, det in enumerate(dets):
        for b, kind in enumerate(kinds):
            axis = ax[a][b]
            for size in sorted({r["size_noise"] for r in runs if r["kind"] == kind}):
                rs = [runs[i] for i in _ok_rows(runs, detector=det, kind=kind, size_noise=size)]
                if not rs:
                    continue
                d = np.sort([r["delay"] for r in rs if r["delay"] is not None and np.isfinite(r["delay"])])
                y = np.arange(1, d.size + 1) / len(rs)
                label = "stuck" if kind == "stuck" else f"{size:g} sigma"
                axis.step(np.concatenate([[0.0], 1000 * d]), np.concatenate([[0.0], y]), where="post",
                          label=f"{label} ({100 * d.size / len(rs):.0f} % detected)")
            _rate_axis(axis, f"{det}, {kind}", "detection delay (ms)", "share of runs detected within",
                       loc="lower right")
    return _save(fig, path)


def draw(fig_dir, runs: list, samples: Samples, coarse: list, fine: list, far: float) -> dict:
    """Every campaign figure into ``fig_dir``; returns name -> path."""
    fig_dir = Path(fig_dir)
    return {"roc": roc(fig_dir / "roc.png", runs, samples),
            "vs_size": vs_size(fig_dir / "vs_size.png", coarse, far),
            "by_sensor": by_sensor(fig_dir / "by_sensor.png", fine),
            "by_sensor_signal": by_sensor(fig_dir / "by_sensor_signal.png", fine, x="size_signal"),
            "delays": delays(fig_dir / "delays.png", runs)}
