"""Plot recorded variables against time (matplotlib, headless): ``armcosim run --plot``.

Variables that share a unit share a panel (``plant.q[1]`` and
``trajectory.qd[1]``, both rad, are overlaid); each panel's y axis names its
unit, the figure is titled (by default with the system's name) and the
legend sits outside the data, right of the panels. Integer and Boolean
variables are drawn as steps (they hold their value between points).
"""

from __future__ import annotations

from pathlib import Path

from .outputs import atomic_output


def unit_groups(names, units=None) -> dict[str, list[str]]:
    """``names`` grouped by unit, in first-seen order (``units``: name -> unit; missing: no unit).

    >>> unit_groups(["a.q", "b.qd", "a.tau"], {"a.q": "rad", "b.qd": "rad", "a.tau": "N.m"})
    {'rad': ['a.q', 'b.qd'], 'N.m': ['a.tau']}
    """
    groups: dict[str, list[str]] = {}
    for name in names:
        unit = (units or {}).get(name) or ""
        groups.setdefault(unit, []).append(name)
    return groups


def plot_results(results, names, out, *, units=None, title=None) -> Path:
    """Save a figure of the recorded variables ``names``: one panel per unit.

    Parameters
    ----------
    results : cosim.Results
        With ``time`` and every name in ``names`` recorded.
    names : sequence of str
        ``component.variable`` names, in legend order.
    out : path-like
        ``.png``, ``.pdf`` or ``.svg`` (the format follows the extension); written atomically.
    units : dict of str to str, optional
        Unit of each name (e.g. from the FMUs' model descriptions); names without one share
        a panel labelled "(no unit)".
    title : str, optional
        Figure title (e.g. the scenario's name and stop time).

    Raises
    ------
    KeyError
        For a name that was not recorded (with the closest names).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = {n: results[n] for n in names}         # an unrecorded name fails here, before drawing
    groups = unit_groups(names, units)
    fig, axes = plt.subplots(len(groups), 1, sharex=True, squeeze=False, layout="constrained",
                             figsize=(9, 2.4 * len(groups) + 0.9))
    types = dict(zip(results.columns, getattr(results, "types", ["Real"] * len(results.columns))))
    for ax, (unit, members) in zip(axes[:, 0], groups.items()):
        for name in members:
            stepped = types.get(name, "Real") != "Real"
            ax.plot(results.time, columns[name], lw=1.1, label=name, drawstyle="steps-post" if stepped else "default")
        ax.set_ylabel(unit or "(no unit)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    axes[-1, 0].set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    out = Path(out)
    try:
        with atomic_output(out) as tmp:   # the format by the target's extension, not the temporary's
            fig.savefig(tmp, dpi=110, format=(out.suffix[1:] or "png").lower())
    finally:
        plt.close(fig)
    return out
