"""The contract every shipped FMU keeps, whatever block it holds.

Validates clean, simulates in fmpy (co-simulation, and model exchange where
offered), runs as a libcosim slave with fmpy's results, and refuses illegal
FMI call orders with fmi2Error and a logged reason, never a crash.
"""
import numpy as np
import pytest
from fmpy import simulate_fmu

from fmi_harness import harness
from fmu.validate import validate
from models.registry import BLOCKS

BLOCK_NAMES = list(BLOCKS)


@pytest.fixture(params=BLOCK_NAMES)
def block_fmu(request, build_block):
    return request.param, build_block(request.param)


def test_validates_clean(block_fmu):
    name, path = block_fmu
    assert validate(path) == []


def test_simulates_in_fmpy_cosimulation(block_fmu):
    name, path = block_fmu
    res = simulate_fmu(str(path), stop_time=0.2, output_interval=0.01)
    assert len(res) >= 20
    for col in res.dtype.names:
        assert np.all(np.isfinite(res[col].astype(float))), col


def test_simulates_in_fmpy_model_exchange_or_refuses_it_clearly(block_fmu):
    name, path = block_fmu
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Model
    from fmi_harness import unzipped
    md = read_model_description(str(path))
    if md.modelExchange is not None:
        res = simulate_fmu(str(path), fmi_type="ModelExchange", stop_time=0.2, output_interval=0.01)
        for col in res.dtype.names:
            assert np.all(np.isfinite(res[col].astype(float))), col
        return
    # a sampled block: co-simulation only, and asking for model exchange fails cleanly
    messages = []
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, calloc, free)
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, inst, st, cat, msg: messages.append(msg.decode()))
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    fmu = FMU2Model(guid=md.guid, unzipDirectory=unzipped(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="me")
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(callbacks=callbacks)
    assert messages == [f"fmi2Instantiate: {name} is a sampled block and offers co-simulation only"]


def _outputs(md):
    return [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]


def test_runs_in_libcosim_like_fmpy(block_fmu):
    name, path = block_fmu
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    h = 1e-3
    n = 100
    execution = CosimExecution.from_step_size(step_size=int(h * 1e9))
    index = execution.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name=name))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    execution.step(n)
    with harness(path) as hs:
        hs.setup()
        outs = _outputs(hs.md)
        for k in range(n):
            hs.fmu.doStep(k * h, h)
        ours = hs.fmu.getReal([v.valueReference for v in outs])
    theirs = observer.last_real_values(index, [v.valueReference for v in outs])
    np.testing.assert_allclose(theirs, ours, rtol=1e-12, atol=1e-12)


def test_refuses_wrong_call_order(block_fmu):
    name, path = block_fmu
    with harness(path) as h:
        assert "fmi2DoStep: expected state StepComplete but was Instantiated" in h.expect_error(
            h.fmu.doStep, 0.0, 1e-3)
        assert "fmi2ExitInitializationMode: expected state InitializationMode but was Instantiated" in \
            h.expect_error(h.fmu.exitInitializationMode)
        h.fmu.setupExperiment(startTime=0.0)
        h.fmu.enterInitializationMode()
        assert "expected state Instantiated but was InitializationMode" in h.expect_error(
            h.fmu.enterInitializationMode)
        h.fmu.exitInitializationMode()
        assert "unknown value reference 99999" in h.expect_error(h.fmu.getReal, [99999])
        assert "communication step size must be > 0" in h.expect_error(h.fmu.doStep, 0.0, 0.0)
        assert "does not continue the last one" in h.expect_error(h.fmu.doStep, 0.5, 1e-3)
        h.fmu.doStep(0.0, 1e-3)
        h.fmu.terminate()
        assert "expected state StepComplete but was Terminated" in h.expect_error(h.fmu.doStep, 1e-3, 1e-3)


def test_refuses_non_finite_inputs_and_setting_outputs(block_fmu):
    name, path = block_fmu
    with harness(path) as h:
        h.setup()
        real_inputs = [v for v in h.md.modelVariables if v.causality == "input" and v.type == "Real"]
        if real_inputs:
            v = real_inputs[0]
            assert f"refusing non-finite value for {v.name}" in h.expect_error(
                h.fmu.setReal, [v.valueReference], [float("nan")])
        out = _outputs(h.md)[0]
        assert f"variable {out.name} is not an input or parameter" in h.expect_error(
            h.fmu.setReal, [out.valueReference], [1.0])
        fixed = [v for v in h.md.modelVariables if v.causality == "parameter" and v.variability == "fixed"
                 and v.type == "Real"]
        if fixed:
            assert f"parameter {fixed[0].name} is fixed" in h.expect_error(
                h.fmu.setReal, [fixed[0].valueReference], [1.0])


def test_a_refused_set_changes_none_of_its_values(block_fmu):
    """Every value of a call is checked before any is stored, whichever one is bad."""
    name, path = block_fmu
    with harness(path) as h:
        h.setup()
        real_inputs = [v for v in h.md.modelVariables if v.causality == "input" and v.type == "Real"]
        if not real_inputs:
            pytest.skip(f"{name} has no Real inputs")
        refs = [v.valueReference for v in real_inputs]
        before = h.fmu.getReal(refs)
        changed = [x + 0.125 for x in before]
        out = _outputs(h.md)[0]
        for bad_ref, bad_value, message in ((refs[-1], float("inf"), "refusing non-finite value"),
                                            (out.valueReference, 1.0, "is not an input or parameter"),
                                            (99999, 1.0, "unknown value reference 99999")):
            assert message in h.expect_error(h.fmu.setReal, refs + [bad_ref], changed + [bad_value])
            assert h.fmu.getReal(refs) == before
        h.fmu.setReal(refs, changed)
        assert h.fmu.getReal(refs) == changed


def test_guid_mismatch_is_refused(block_fmu):
    name, path = block_fmu
    from fmpy.fmi2 import FMU2Slave
    from fmi_harness import unzipped
    from fmpy import read_model_description
    md = read_model_description(str(path))
    fmu = FMU2Slave(guid="{not-the-guid}", unzipDirectory=unzipped(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate()
