"""Helpers of the interop tests (``tests/test_interop_*.py``).

Every interop test names the cell of the interop matrix it backs with
:func:`cell`; ``python benchmarks/interop.py`` runs these tests and builds the
matrix from their outcomes and notes, so no cell exists without a test.
"""
from __future__ import annotations

import json

#: User property under which a test names its matrix cell.
CELL_PROPERTY = "interop_cell"


def cell(record_property, tool: str, artefact: str, note: str = "") -> None:
    """Name (at the start) or annotate (at the end) the matrix cell this test backs.

    Parameters
    ----------
    record_property : pytest fixture
    tool : str
        Matrix column, e.g. ``"Ecos"``.
    artefact : str
        Matrix row, e.g. ``"arm2dof.fmu"`` or ``"pd.ssp"``.
    note : str
        What was measured (shown in the cell), e.g. ``"max |diff| 2e-14"``.
    """
    record_property(CELL_PROPERTY, json.dumps({"tool": tool, "artefact": artefact, "note": note}))


def fmt(x: float) -> str:
    """A difference for a cell: ``0`` or ``3e-14``."""
    return "0" if x == 0 else f"{x:.0e}"
