"""The README's rule for where things go (cosim/locations.py): the checkout's build/ and results/
when inside one, else the per-user data directory; ARMCOSIM_BUILD moves the build root."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from cosim import locations
from cosim.cli import main


@pytest.fixture
def places(tmp_path, monkeypatch):
    monkeypatch.delenv("ARMCOSIM_BUILD", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    checkout = tmp_path / "clone"
    (checkout / "docs" / "deep").mkdir(parents=True)
    (checkout / "pyproject.toml").write_text('[project]\nname = "armcosim"\nversion = "0.1.0"\n')
    other = tmp_path / "other"
    other.mkdir()
    (other / "pyproject.toml").write_text('[project]\nname = "somethingelse"\n')
    return tmp_path, checkout, other


def test_inside_a_checkout_everything_goes_to_its_root(places, monkeypatch):
    _, checkout, _ = places
    monkeypatch.chdir(checkout / "docs" / "deep")
    assert locations.project_root() == checkout
    assert locations.build_root() == checkout / "build"
    assert locations.results_dir("paper") == checkout / "results" / "paper"


def test_elsewhere_everything_goes_to_the_per_user_directory(places, monkeypatch):
    tmp, _, other = places
    for where in (tmp, other):                      # another project is not ours
        monkeypatch.chdir(where)
        assert locations.project_root() is None
        assert locations.build_root() == tmp / "data" / "armcosim" / "build"
        assert locations.results_dir("campaign") == tmp / "data" / "armcosim" / "results" / "campaign"
    monkeypatch.delenv("XDG_DATA_HOME")
    assert locations.user_data_dir() == Path.home() / ".local" / "share" / "armcosim"


def test_armcosim_build_moves_the_build_root_only(places, monkeypatch):
    tmp, checkout, _ = places
    monkeypatch.chdir(checkout)
    monkeypatch.setenv("ARMCOSIM_BUILD", str(tmp / "b"))
    assert locations.build_root() == tmp / "b"
    assert locations.results_dir("paper") == checkout / "results" / "paper"


def test_using_build_root_restores_what_was_there(places, monkeypatch):
    tmp, _, _ = places
    with locations.using_build_root(tmp / "x"):
        assert os.environ["ARMCOSIM_BUILD"] == str(tmp / "x")
    assert "ARMCOSIM_BUILD" not in os.environ
    monkeypatch.setenv("ARMCOSIM_BUILD", "before")
    with locations.using_build_root(tmp / "y"):
        pass
    assert os.environ["ARMCOSIM_BUILD"] == "before"
    with locations.using_build_root(None):
        assert os.environ["ARMCOSIM_BUILD"] == "before"


def test_the_one_definition_is_used_everywhere():
    import cosim.system
    import workflows.paths
    assert cosim.system.build_root is locations.build_root
    assert workflows.paths.build_root is locations.build_root


def test_where_says_where_and_why(places, monkeypatch, capsys):
    tmp, checkout, _ = places
    monkeypatch.chdir(checkout / "docs")
    assert main(["where"]) == 0
    out = capsys.readouterr().out
    assert f"build root  {checkout / 'build'}" in out and f"inside the armcosim checkout {checkout}" in out
    monkeypatch.chdir(tmp)
    assert main(["where"]) == 0
    assert "outside any armcosim checkout" in capsys.readouterr().out


def test_default_outputs_follow_the_rule(places, monkeypatch):
    """reproduce's and campaign's default --out are the rule's results directories, seen from where you are."""
    from cosim.cli import build_parser
    _, checkout, _ = places
    monkeypatch.chdir(checkout / "docs")
    args = build_parser().parse_args(["reproduce"])
    assert Path(args.out) == checkout / "results" / "paper"
    args = build_parser().parse_args(["campaign"])
    assert Path(args.out) == checkout / "results" / "campaign"
