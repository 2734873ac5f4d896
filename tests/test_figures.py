"""The paper's figures are readable: each one opens, has a sensible size and is not blank; the zoom
inset appears where the final error is the point; the notes name what a reader would stop at.

Drawn from synthetic results (no simulation: a second); the figures of a real shortened run are
checked the same way in tests/test_reproduce.py.
"""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from cosim.observers import Results
from workflows import figure_notes, figures

T = np.round(np.arange(0, 3001) * 1e-3, 9)          # 3 s at 1 ms


def _results(transient=4.0, fault=(2, 0.0, 1.0), startup_alarm=0.4, wrong_until=0.2):
    """A run with a decaying start-up error, one bias fault on channel ``fault[0]`` and a detector."""
    cols, data, types = [], [], []

    def add(name, values, type_="Real"):
        cols.append(name), data.append(np.asarray(values, float)), types.append(type_)

    e = np.radians(transient * np.exp(-8 * T) + 0.01 * np.sin(3 * T))
    qd = np.column_stack([0.5 * T, 1.4 + 0.3 * np.sin(T)])
    for j in (1, 2):
        add(f"trajectory.qd[{j}]", qd[:, j - 1])
        add(f"plant.q[{j}]", qd[:, j - 1] - (e if j == 2 else -0.5 * e))
    add("trajectory.xd", 1.5 * np.cos(T)), add("trajectory.yd", np.sin(T))
    add("plant.x", 1.5 * np.cos(T) + 0.01), add("plant.y", np.sin(T))
    ch, t_on, t_off = fault
    on = (T >= t_on) & (T < t_off)
    for k in range(1, 7):
        z = np.sin(T * k) + (60 * np.exp(-40 * T) if k == 6 else 0) + (0.25 * on if k == ch else 0)
        add(f"sensors.z[{k}]", z)
        add(f"sensors.fault_active[{k}]", on if k == ch else np.zeros_like(T), "Boolean")
    alarm = on | (T < startup_alarm)
    add("fdi.alarm", alarm, "Boolean")
    add("fdi.sensor", np.where(alarm, np.where(T < wrong_until, 6, ch), 0), "Integer")
    add("fdi.T", np.where(alarm, 100.0, 1.0) + 1e6 * np.exp(-30 * T)), add("fdi.T_limit", np.full_like(T, 6.25))
    add("fdi.Q", np.where(alarm, 1.0, 0.05)), add("fdi.Q_limit", np.full_like(T, 0.28))
    return Results(T, np.column_stack(data), cols, types)


def _readable(path, min_size=(500, 300)):
    with Image.open(path) as im:
        assert im.format == "PNG"
        w, h = im.size
        assert w >= min_size[0] and h >= min_size[1], im.size
        grey = im.convert("L")
        colors = grey.getcolors(maxcolors=1 << 16)
        assert colors is not None and len(colors) > 20, f"{path.name} looks blank"
        lo, hi = grey.getextrema()
        assert hi - lo > 100, f"{path.name} has no contrast"


@pytest.fixture(scope="module")
def run():
    return _results()


def test_every_figure_opens_and_is_not_blank(run, tmp_path):
    made = [figures.path_figure(run, tmp_path / "fig02.png"),
            figures.controller_figure(run, tmp_path / "fig04.png", title="nn"),
            figures.controller_figure(run, tmp_path / "fig05.png", title="PD", with_path=False),
            figures.pair_figure(run, run, tmp_path / "fig06.png", titles=("a", "b")),
            figures.sensors_figure(run, tmp_path / "fig08.png", title="normal"),
            figures.isolation_figure({"a": run, "b": run}, tmp_path / "fig09.png"),
            figures.closed_loop_figure(run, run, tmp_path / "fig10.png")]
    for path in made:
        _readable(path)


def _axes_of(monkeypatch, draw):
    """The axes (and insets) of the figure ``draw`` builds, captured before it is closed."""
    import matplotlib.pyplot as plt
    seen = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: seen.append(fig) or path)
    draw()
    (fig,) = seen
    found = fig.axes + [child for ax in fig.axes for child in ax.child_axes]
    plt.close(fig)
    return fig, found


def test_a_transient_that_dwarfs_the_final_error_gets_a_zoom_inset(run, monkeypatch, tmp_path):
    fig, axes = _axes_of(monkeypatch, lambda: figures.controller_figure(run, tmp_path / "x.png", title="nn"))
    insets = [a for a in axes if a.get_title().startswith("zoom: t > 1 s")]
    assert len(insets) == 1
    lo, hi = insets[0].get_ylim()
    assert hi - lo < 0.1                              # the late error (0.01 deg) at its own scale
    legend = [t.get_text() for ax in fig.axes for leg in [ax.get_legend()] if leg for t in leg.get_texts()]
    assert any("(final " in t for t in legend) and any("transient" in t for t in legend)


def test_no_inset_when_there_is_no_transient(monkeypatch, tmp_path):
    calm = _results(transient=0.0)
    _, axes = _axes_of(monkeypatch, lambda: figures.controller_figure(calm, tmp_path / "x.png", title="ct"))
    assert not [a for a in axes if a.get_title().startswith("zoom")]


def test_sensor_panels_are_scaled_past_the_start_up_spike(run, monkeypatch, tmp_path):
    fig, axes = _axes_of(monkeypatch, lambda: figures.sensors_figure(run, tmp_path / "x.png", title="t"))
    z6 = next(a for a in axes if a.get_title() == "z[6]")
    lo, hi = z6.get_ylim()
    assert hi < 5                                      # not the 60 rad/s2 spike's scale
    assert any("start-up off scale" in t.get_text() for t in z6.texts)
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert any("fault active" in t for t in labels) and any("start-up" in t for t in labels)


def test_the_isolation_legend_is_off_the_data(run, monkeypatch, tmp_path):
    fig, axes = _axes_of(monkeypatch, lambda: figures.isolation_figure({"a": run}, tmp_path / "x.png"))
    assert all(a.get_legend() is None for a in axes)   # one figure legend, under the panels
    (legend,) = fig.legends
    assert {"true faulty channel", "isolated sensor", "alarm"} <= {t.get_text() for t in legend.get_texts()}


def test_notes_name_what_the_figures_show(run):
    text = figure_notes.transient("fig. 4, nn", run)
    assert text.startswith("fig. 4, nn: the error starts at") and "zoom inset" in text
    assert figure_notes.transient("calm", _results(transient=0.0)) is None
    clean = _results(fault=(2, 9.0, 9.5))              # no fault inside the run
    text = figure_notes.startup_alarms("fig. 8", clean, faulted=run)
    assert "alarms from t = 0 to 0.39 s" in text and "The fault on z[2] starts inside that window" in text
    text = figure_notes.isolations("fig. 9", run)
    assert "name another channel (z[6]) at t = 0.00 .. 0.19 s" in text
    text = figure_notes.closed_loop("fig. 10", run)
    assert "inside the fault window [0.00, 1.00) s" in text
