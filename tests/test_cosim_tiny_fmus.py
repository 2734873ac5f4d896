"""The tiny test FMUs of tiny_systems build."""
from pathlib import Path


def test_tiny_fmus_build(tiny_fmus):
    assert all(Path(p).is_file() for p in tiny_fmus.values())
