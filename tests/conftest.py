"""Shared fixtures: FMUs built once per test session (through the build cache)."""
from __future__ import annotations

import tempfile

import pytest

#: the tiny test FMUs and SSP helpers of the master's tests (fixture tiny_fmus); foreign FMUs
#: of the contract tests; the interop tests' cell naming and per-block fixture (shipped_fmu)
pytest_plugins = ["tiny_systems", "foreign_fmus", "interop_support"]


@pytest.fixture(scope="session", autouse=True)
def _temporary_files_under_pytest(tmp_path_factory):
    """This process's temporary files go under pytest's base directory, which pytest prunes:
    fmpy leaves what it unpacked when a simulation raises, and several tests expect one to."""
    saved = tempfile.tempdir
    tempfile.tempdir = str(tmp_path_factory.mktemp("tmp"))
    yield
    tempfile.tempdir = saved


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A session-wide directory for built FMUs."""
    return tmp_path_factory.mktemp("fmus")


def _builder(out, **options):
    """``build(name)`` -> path of the FMU of registered block ``name`` in ``out``, built once."""
    from fmu.build import build_fmu
    from models.registry import make_block
    made = {}

    def _build(name):
        if name not in made:
            made[name] = build_fmu(make_block(name), out, **options)
        return made[name]
    return _build


@pytest.fixture(scope="session")
def build_block(fmu_dir):
    """``build_block(name)`` -> path of the FMU of registered block ``name``."""
    return _builder(fmu_dir)


@pytest.fixture(scope="session")
def build3(tmp_path_factory):
    """``build3(name)`` -> path of the FMI 3 FMU of registered block ``name``."""
    return _builder(tmp_path_factory.mktemp("fmus3"), fmi_version=3)


@pytest.fixture(scope="session")
def plant_fmu(build_block):
    """Path of arm2dof.fmu."""
    return build_block("arm2dof")
