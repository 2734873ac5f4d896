"""pytest plugin: hold your FMU to a slot's contract in your own CI.

Installed with armcosim (entry point ``pytest11``), so in any project::

    pytest --armcosim-block controller=path/to/my.fmu [--armcosim-block fdi=det.fmu ...]

adds one test item per check of :mod:`cosim.check_block` (the same checks as
``armcosim check-block``, one source of truth), named
``armcosim-block[controller:my.fmu]::behaviour`` and so on. A failed check
fails its item with the check's reason; a warning passes and is reported as a
``pytest`` warning; a skipped check is a skip. The checks of one FMU run once
per session (the first item runs them all). Without the option the plugin
does nothing (and imports nothing heavy).
"""

from __future__ import annotations

import warnings

import pytest


class ContractWarning(UserWarning):
    """A check of an FMU's slot contract ended with a warning."""


def pytest_addoption(parser):
    group = parser.getgroup("armcosim", "armcosim block contracts")
    group.addoption("--armcosim-block", action="append", default=[], metavar="SLOT=FILE.fmu",
                    help="check FILE.fmu against the armcosim slot contract SLOT (trajectory, controller, "
                         "plant, sensors, fdi); repeatable")


def _parse(spec: str):
    from .contracts import SLOT_NAMES

    slot, sep, path = spec.partition("=")
    if not sep or slot not in SLOT_NAMES or not path:
        raise pytest.UsageError(f"--armcosim-block {spec!r}: expected SLOT=FILE.fmu with SLOT one of "
                                f"{', '.join(SLOT_NAMES)}")
    return slot, path


class _Reports:
    """One check_block run per (slot, FMU), shared by its items."""

    def __init__(self):
        self.done = {}

    def get(self, slot, path):
        from .check_block import check_block

        key = (slot, path)
        if key not in self.done:
            self.done[key] = check_block(slot, path)
        return self.done[key]


class ContractItem(pytest.Item):
    """One check of one FMU's slot contract."""

    def __init__(self, *, slot, path, check, reports, **kw):
        super().__init__(**kw)
        self.slot, self.path, self.check, self.reports = slot, path, check, reports

    def runtest(self):
        from pathlib import Path

        if not Path(self.path).is_file():
            raise ContractFailure(f"{self.path}: FMU not found")
        result = self.reports.get(self.slot, self.path).result(self.check)
        if result.status == "fail":
            raise ContractFailure(f"{self.check}: {result.message}")
        if result.status == "skip":
            pytest.skip(result.message)
        if result.status == "warn":
            warnings.warn(f"{self.path} ({self.slot}) {self.check}: {result.message}", ContractWarning)

    def repr_failure(self, excinfo, style=None):
        if isinstance(excinfo.value, ContractFailure):
            return f"{self.path} does not fill the {self.slot} slot: {excinfo.value}"
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.path, None, self.name


class ContractFailure(AssertionError):
    """A required check failed (reported without a traceback)."""


def pytest_collection_modifyitems(session, config, items):
    specs = config.getoption("armcosim_block", default=[])
    if not specs:
        return
    from pathlib import Path

    from .check_block import CHECKS

    reports = _Reports()
    for spec in specs:
        slot, path = _parse(spec)
        for check in CHECKS:
            items.append(ContractItem.from_parent(session, name=f"armcosim-block[{slot}:{Path(path).name}]::{check}",
                                                  slot=slot, path=path, check=check, reports=reports))
