"""Plot recorded variables against time (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

from .outputs import atomic_output


def plot_results(results, names, out) -> Path:
    """Save a figure with one subplot per variable in ``names``.

    Raises
    ------
    KeyError
        For a name that was not recorded (with the closest names).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = [results[n] for n in names]
    fig, axes = plt.subplots(len(cols), 1, sharex=True, figsize=(8, 2.2 * len(cols) + 0.6), squeeze=False)
    for ax, name, col in zip(axes[:, 0], names, cols):
        ax.plot(results.time, col, lw=1)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    out = Path(out)
    try:
        with atomic_output(out) as tmp:   # the format by the target's extension, not the temporary's
            fig.savefig(tmp, dpi=110, format=(out.suffix[1:] or "png").lower())
    finally:
        plt.close(fig)
    return out
