"""The artefact provider behind cosim: missing or stale build-root FMUs are (re)made."""
import shutil

from fmpy import read_model_description

import cosim
from fmu.build import build
from models.registry import make_block


def test_a_stale_build_root_fmu_is_replaced_by_the_current_block(tmp_path, monkeypatch, plant_fmu):
    monkeypatch.setenv("ARMCOSIM_BUILD", str(tmp_path / "build"))
    fmus = tmp_path / "build" / "fmus"
    fmus.mkdir(parents=True)
    shutil.copyfile(plant_fmu, fmus / "pd.fmu")          # the wrong (stale) file
    cosim.load("pd")
    current = build(make_block("pd"), tmp_path / "ref")
    assert read_model_description(str(fmus / "pd.fmu")).guid == current.guid
    assert (fmus / "trajectory.fmu").exists() and (fmus / "arm2dof.fmu").exists()


def test_missing_fmus_are_built_on_load(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMCOSIM_BUILD", str(tmp_path / "b"))
    res = cosim.load("pd").simulate(stop_time=0.01)
    assert len(res.time) == 11
