"""The paper's figures (2-10) from co-simulation results, as PNG files (matplotlib Agg).

Every function takes results objects (``time``, ``columns``, ``res[name]``)
and an output path, draws one figure and returns the path. The file names
used by :mod:`workflows.reproduce` are in :data:`FIGURES`.
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from workflows import paper_table  # noqa: E402
from workflows.evaluate import STARTUP, sample_rows  # noqa: E402
from workflows.paper_table import joint_errors  # noqa: E402

#: file name -> what it shows (the paper's figure number first).
FIGURES = {
    "fig02_path.png": "fig. 2: the desired path in Cartesian and joint space",
    "fig03_rls.png": "fig. 3: offline RLS training of the nn controller (residual and theta per step)",
    "fig04_nn.png": "fig. 4: nn controller: path followed and error dynamics",
    "fig05_pd.png": "fig. 5: PD controller: error dynamics",
    "fig06_ct.png": "fig. 6: computed torque, exact model and mass matrix x 0.4",
    "fig07_adaptive.png": "fig. 7: adaptive controller: path followed and error dynamics",
    "fig08_normal.png": "fig. 8: sensor data under normal operation, T and Q against their limits",
    "fig09_faulty.png": "fig. 9 (left): faulty sensor data, T and Q against their limits",
    "fig09_isolation.png": "fig. 9 (right): alarm and isolated sensor against the true faulty channel",
    "fig10_closed_loop.png": "fig. 10: closed loop under faults, with and without accommodation",
}

CHANNEL_LABELS = ["q1 (rad)", "q2 (rad)", "q1' (rad/s)", "q2' (rad/s)", "q1'' (rad/s²)", "q2'' (rad/s²)"]

#: Colours of the marked time spans (and their legend entries).
FAULT_COLOR, STARTUP_COLOR = "tab:red", "0.55"
#: A zoom inset is drawn when the error after the transient spans less than this share of the whole.
ZOOM_BELOW = 0.25


def _save(fig, path) -> Path:
    path = Path(path)
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _col(res, name):
    return np.asarray(res[name], float)


def _legend_below(ax, ncol=3, handles=None):
    """The legend under the axes, off the data."""
    kw = {"handles": handles} if handles is not None else {}
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=ncol, fontsize=8, frameon=False, **kw)


def _mark_span(ax, t0, t1, kind, label=None):
    """Shade ``t0 <= t < t1``: ``kind`` "fault" (red) or "startup" (grey, hatched)."""
    if kind == "fault":
        return ax.axvspan(t0, t1, color=FAULT_COLOR, alpha=0.12, lw=0, label=label)
    return ax.axvspan(t0, t1, facecolor=STARTUP_COLOR, alpha=0.18, hatch="///", edgecolor="0.45", lw=0,
                      label=label)


def span_handles(faults=True, startup=None):
    """Legend entries for the shaded spans (fault active; the start-up window of ``startup`` s)."""
    from matplotlib.patches import Patch

    out = []
    if faults:
        out.append(Patch(color=FAULT_COLOR, alpha=0.12, label="fault active (sensors.fault_active)"))
    if startup:
        out.append(Patch(facecolor=STARTUP_COLOR, alpha=0.18, hatch="///", edgecolor="0.45",
                         label=f"start-up, t < {startup:g} s (not normal operation)"))
    return out


def _errors_axis(ax, res, title, *, zoom=True):
    """Error dynamics ``qd - q`` with the transient marked, the final errors in the legend and, when
    the transient dwarfs what follows, a zoom inset on the error after it. Returns the inset or None."""
    e = joint_errors(res)
    t = np.asarray(res.time, float)
    stop = float(t[-1])
    cut = paper_table.transient_cut(stop)
    row = paper_table.tracking_row("run", res, stop)
    finals = row.final if row.ok else (float("nan"), float("nan"))
    _mark_span(ax, t[0], cut, "startup")
    for j in (0, 1):
        ax.plot(t, e[:, j], label=f"e{j + 1} = qd{j + 1} - q{j + 1} (final {finals[j]:.4f} deg)")
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("error (deg)")
    ax.set_title(title)
    handles, _ = ax.get_legend_handles_labels()
    shade = span_handles(faults=False, startup=cut)
    shade[0].set_label(f"transient, t < {cut:g} s (not in the RMS)")
    _legend_below(ax, ncol=1, handles=handles + shade)
    after = t > cut
    whole, late = np.nanmax(np.abs(e)), np.nanmax(np.abs(e[after])) if after.any() else np.nan
    if not (zoom and np.isfinite(late) and late < ZOOM_BELOW * whole):
        return None
    lo, hi = ax.get_ylim()
    level = (np.nanmean(e[after]) - lo) / (hi - lo)       # where the late data sit, in axes fractions
    inset = ax.inset_axes([0.42, 0.52 if level < 0.5 else 0.06, 0.55, 0.40])
    for j in (0, 1):
        inset.plot(t[after], e[after, j], lw=1)
    inset.axhline(0.0, color="0.6", lw=0.5)
    inset.set_title(f"zoom: t > {cut:g} s (max |e| {late:.3g} deg)", fontsize=7)
    inset.tick_params(labelsize=7)
    inset.grid(True, alpha=0.3)
    return inset


def _path_axis(ax, res, title):
    ax.plot(_col(res, "trajectory.xd"), _col(res, "trajectory.yd"), "--", label="desired")
    if "plant.x" in res.columns:
        ax.plot(_col(res, "plant.x"), _col(res, "plant.y"), lw=0.9, label="robot tip")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    _legend_below(ax, ncol=2)


def path_figure(res, path) -> Path:
    """Fig. 2: the ellipse in Cartesian space and ``qd`` in joint space."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.4), layout="constrained")
    a.plot(_col(res, "trajectory.xd"), _col(res, "trajectory.yd"), label="desired tip path")
    a.plot([0.0], [0.0], "ko", ms=4, label="base")
    a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("x (m)")
    a.set_ylabel("y (m)")
    a.set_title("trajectory in Cartesian space")
    _legend_below(a, ncol=2)
    for j in (1, 2):
        b.plot(res.time, _col(res, f"trajectory.qd[{j}]"), label=f"qd{j}")
    b.set_xlabel("time (s)")
    b.set_ylabel("joint angle (rad)")
    b.set_title("trajectory in joint space")
    _legend_below(b, ncol=2)
    return _save(fig, path)


def controller_figure(res, path, title, *, with_path=True) -> Path:
    """Figs. 4, 5, 7: (path followed and) error dynamics of one controller."""
    if with_path:
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.8), layout="constrained")
        _path_axis(a, res, f"{title}: path")
    else:
        fig, b = plt.subplots(1, 1, figsize=(6, 4.8), layout="constrained")
    _errors_axis(b, res, f"{title}: error dynamics")
    return _save(fig, path)


def pair_figure(left, right, path, titles) -> Path:
    """Fig. 6: error dynamics of two runs side by side."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8), layout="constrained")
    for ax, res, title in zip(axes, (left, right), titles):
        _errors_axis(ax, res, title)
    return _save(fig, path)


def fault_spans(res, channel=None, truth="sensors"):
    """``(t0, t1)`` of every interval where ``truth.fault_active`` (of one channel, or any) is true."""
    chans = [channel] if channel else range(1, 7)
    t = res.time
    spans = []
    for c in chans:
        name = f"{truth}.fault_active[{c}]"
        if name not in res.columns:
            continue
        on = _col(res, name) > 0.5
        edges = np.diff(np.concatenate([[0], on.astype(int), [0]]))
        spans += [(t[a], t[min(b, len(t) - 1)]) for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))]
    return spans


def _shade_faults(ax, res, channel=None, truth="sensors"):
    """Shade the intervals where ``truth.fault_active`` (one channel or any) is true."""
    for a, b in fault_spans(res, channel, truth):
        _mark_span(ax, a, b, "fault")


def _focus(ax, t, y, startup):
    """Scale the y axis to the data after start-up (a start-up spike would flatten everything after
    it); say so on the panel when the spike is cut off."""
    late = y[t >= startup]
    if late.size == 0 or not np.isfinite(late).all():
        return
    lo, hi = float(late.min()), float(late.max())
    pad = 0.08 * (hi - lo or abs(hi) or 1.0)
    lo, hi = lo - pad, hi + pad
    if y.min() < lo or y.max() > hi:
        ax.set_ylim(lo, hi)
        extreme = y.max() if y.max() > hi else y.min()
        ax.text(0.01, 0.97 if extreme > hi else 0.03, f"start-up off scale (to {extreme:.3g})", fontsize=7,
                transform=ax.transAxes, va="top" if extreme > hi else "bottom", color="0.3",
                bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1})


def sensors_figure(res, path, title, detector="fdi", startup=STARTUP) -> Path:
    """Figs. 8 and 9 (left): the six measured channels and the detector's T and Q against their limits.

    Fault windows are shaded red, the start-up window (``startup`` s, where the nn scenario's 95 %
    initial state drives T far above its limit with no fault at all) grey; the channel panels are
    scaled to the data after start-up, so a fault's step is visible next to the start-up spike.
    """
    rows = sample_rows(res.time)
    t = res.time[rows]
    fig, axes = plt.subplots(4, 2, figsize=(10, 10), sharex=True, layout="constrained")
    for i in range(6):
        ax = axes[i // 2, i % 2]
        _shade_faults(ax, res, i + 1)
        _mark_span(ax, t[0], startup, "startup")
        z = _col(res, f"sensors.z[{i + 1}]")[rows]
        ax.plot(t, z, lw=0.8)
        _focus(ax, t, z, startup)
        ax.set_ylabel(CHANNEL_LABELS[i], fontsize=8)
        ax.set_title(f"z[{i + 1}]", fontsize=9)
    for ax, stat in zip(axes[3], ("T", "Q")):
        _shade_faults(ax, res)
        _mark_span(ax, t[0], startup, "startup")
        ax.semilogy(t, np.maximum(_col(res, f"{detector}.{stat}")[rows], 1e-12), lw=0.8, label=stat)
        ax.semilogy(t, _col(res, f"{detector}.{stat}_limit")[rows], "r--", lw=1, label=f"{stat}_limit")
        ax.set_title(f"{stat} against its limit", fontsize=9)
        ax.set_xlabel("time (s)")
        ax.legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    fig.legend(handles=span_handles(faults=bool(fault_spans(res)), startup=startup), loc="outside lower center",
               ncol=2, fontsize=8, frameon=False)
    return _save(fig, path)


def isolation_figure(runs: dict, path, truth="sensors", detector="fdi", startup=STARTUP) -> Path:
    """Fig. 9 (right): per detector run, the alarm and the isolated sensor against the truth.

    Parameters
    ----------
    runs : dict
        Label -> results of a run with ``sensors.fault_active[1..6]``,
        ``fdi.alarm`` and ``fdi.sensor``.
    """
    fig, axes = plt.subplots(len(runs), 1, figsize=(10, 2.9 * len(runs) + 0.8), squeeze=False, sharex=True,
                             layout="constrained")
    handles = None
    for ax, (label, res) in zip(axes[:, 0], runs.items()):
        rows = sample_rows(res.time)
        t = res.time[rows]
        active = np.column_stack([_col(res, f"{truth}.fault_active[{i}]")[rows] > 0.5 for i in range(1, 7)])
        true_ch = np.where(active.any(axis=1), active.argmax(axis=1) + 1, 0)
        alarm = _col(res, f"{detector}.alarm")[rows] > 0.5
        sensor = np.rint(_col(res, f"{detector}.sensor")[rows])
        _mark_span(ax, t[0], startup, "startup")
        ax.step(t, true_ch, where="post", color="k", lw=2.5, alpha=0.35, label="true faulty channel")
        ax.plot(t, np.where(alarm, sensor, np.nan), "o", ms=2.5, color="tab:blue", label="isolated sensor")
        ax.plot(t, np.where(alarm, -0.5, np.nan), "|", color="tab:red", ms=6, label="alarm")
        ax.set_yticks(range(0, 7))
        ax.set_ylim(-1, 6.8)
        ax.set_ylabel("channel (0 = none)")
        ax.set_title(f"detection and isolation: {label}", fontsize=10)
        handles = ax.get_legend_handles_labels()[0]
    axes[-1, 0].set_xlabel("time (s)")
    fig.legend(handles=handles + span_handles(faults=False, startup=startup), loc="outside lower center", ncol=4,
               fontsize=8, frameon=False)
    return _save(fig, path)


#: Errors beyond this (deg) are drawn as gaps: the last rows of a diverged, failed run.
DIVERGED = 180.0


def closed_loop_figure(with_acc, without_acc, path, notes=None) -> Path:
    """Fig. 10: tracking error under faults, controller fed by ``zhat`` vs by raw ``z``.

    Parameters
    ----------
    with_acc, without_acc : results or None
        The two runs (partial results of a failed run are drawn up to the failure).
    notes : sequence of 2 str or None, optional
        Shown under each panel's title (e.g. why a run failed).
    """
    notes = list(notes) if notes is not None else [None, None]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for col, (res, title) in enumerate(((with_acc, "with accommodation (controller fed by zhat)"),
                                        (without_acc, "without accommodation (controller fed by z)"))):
        ax = axes[0, col]
        if notes[col]:
            title += "\n" + "\n".join(textwrap.wrap(notes[col], 70)[:2])
        if res is None or len(res.time) == 0:
            ax.text(0.5, 0.5, "run failed", ha="center", va="center", transform=ax.transAxes)
            ax.set_title(title, fontsize=9)
            continue
        _shade_faults(ax, res)
        e = joint_errors(res)
        e = np.where(np.isfinite(e) & (np.abs(e) < DIVERGED), e, np.nan)
        ax.plot(res.time, e[:, 0], label="e1")
        ax.plot(res.time, e[:, 1], label="e2")
        ax.set_ylabel("error qd - q (deg)")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=8)
        ax2 = axes[1, col]
        rows = sample_rows(res.time)
        alarm = _col(res, "fdi.alarm")[rows] > 0.5
        _shade_faults(ax2, res)
        ax2.plot(res.time[rows], np.where(alarm, _col(res, "fdi.sensor")[rows], np.nan), "o", ms=2)
        ax2.set_ylim(-0.5, 6.5)
        ax2.set_ylabel("isolated sensor")
        ax2.set_xlabel("time (s)")
    fig.suptitle("robot control under sensor faults (shaded: a fault is active)")
    return _save(fig, path)
