"""Every shipped scenario, exported with ``armcosim export``, run to its end in libcosim and Ecos.

What "reproduces ours" means per engine (docs/INTEROP.md explains the why):

libcosim
    A fixed-step Jacobi master like ours with ``algorithm="jacobi"``: every
    output equals our Jacobi run bit for bit, so every headline figure does.
Ecos
    Its dynamics are Jacobi's, but after each step it sets the new inputs and
    reads every output again, so a row at ``t`` shows a direct-feedthrough output
    re-evaluated at ``(x(t), u(t))`` where our row shows it under the inputs
    held over the step. Checked to ``ECOS_TOL`` on every component not fed by a
    sampled block: outputs without feedthrough against our Jacobi row, the
    others against the FMU re-evaluated (model exchange) at our Jacobi state
    and inputs. Sampled blocks stepped at 10 ms see their inputs one base step
    (1 ms) before the sample instant in Ecos, against none in our Gauss-Seidel
    run and 10 ms under Jacobi: their detection figures are compared with our
    Gauss-Seidel run within ``DETECTION_BOUND``, the tracking figures of a loop
    closed through them with our Jacobi run within ``TRACKING_BOUND_*``. Sampled
    blocks stepped at the base step (fdi_closed_loop) are stepped as our Jacobi
    master steps them: every headline figure equals our Jacobi run's to
    ``ECOS_TOL``. That needs the consistent initial inputs the export binds
    (``System.initial_inputs``): Ecos propagates the initial outputs once per
    component, and the loop plant -> sensors -> fdi -> controller -> plant ->
    sensors -> fdi has one hop more.

Headline figures (:func:`workflows.interop.headline`): tracking error ``qd - q``
at the last sample and its RMS after the transient, and detection rate,
false-alarm rate and isolation accuracy, all computed on the engines' rows
(``t = h .. n h``) and the same rows of ours.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass, field

import numpy as np
import pytest
from fmpy import read_model_description

import cosim
from cosim import foreign
from cosim.errors import ModelError
from cosim.observers import Results
from cosim.ssp import read_ssp
from fmi_harness import harness
from interop_support import cell, fmt
from standin_params import private_build_root
from workflows.interop import DETECTION, TRACKING, engine_rows, headline

SCENARIOS = sorted(cosim.scenarios())
STEP = 1e-3
#: Ecos against our Jacobi run (it sums time in floating point: t += h), scaled by 1 + |value|
ECOS_TOL = 1e-9
#: |detection rate|, |false-alarm rate|, |isolation accuracy| differences, Ecos against our
#: Gauss-Seidel run. Over sensor seeds 1..10 the largest seen were 0, 0.016 and 0.0064 (fdi_paper)
#: and 0, 0.0032, 0 (fdi_model): a 1 ms earlier position flips decisions of samples lying at the
#: threshold, 1 sample being 0.3 % of a lap's 315 fault-free or 313 faulty samples.
DETECTION_BOUND = 0.03
#: Tracking errors (deg) when the controller is fed by sampled blocks (Ecos's timing differs from
#: Jacobi's there): the larger of these, against our Jacobi run.
TRACKING_BOUND_DEG, TRACKING_BOUND_REL = 0.02, 0.10
#: fmpy.ssp (given the bindings) against our Jacobi run, tracking figures (deg): it starts every
#: connector at 0 instead of exchanging initial values, a transient that decays within the lap.
FMPY_SSP_TRACKING_DEG = 1e-3
#: Further sensor seeds on which these scenarios must meet the same bounds in Ecos: a detector in
#: the loop makes the figures depend on the whole run, not on the shipped seed's luck (before the
#: export bound the initial inputs, fdi_closed_loop met them on seed 1 and missed on seed 4).
ECOS_MORE_SEEDS = {"fdi_closed_loop": (4,)}


@pytest.fixture(scope="module")
def build_root(tmp_path_factory):
    """A private build root: FMUs from the shared cache, the nn training and detector fits made here."""
    with private_build_root(tmp_path_factory) as root:
        yield root


@dataclass
class Scenario:
    """One exported scenario, our two runs of it, and what the comparisons need to know."""

    name: str
    ssp: object
    stop: float
    gs: Results
    jacobi: Results
    jacobi_error: str | None
    desc: object
    sampled: set = field(default_factory=set)      # components stepped at their sample period
    fed_by_sampled: set = field(default_factory=set)  # sampled ones and everything downstream

    def component(self, name):
        return self.desc.component(name)


def _simulate(system, stop, algorithm):
    try:
        return system.simulate(stop_time=stop, step=STEP, algorithm=algorithm, progress=False), None
    except ModelError as exc:
        return exc.partial, str(exc)


def _downstream(desc, start):
    seen, todo = set(start), list(start)
    while todo:
        a = todo.pop()
        for c in desc.connections:
            if c.start_element == a and c.end_element not in seen:
                seen.add(c.end_element)
                todo.append(c.end_element)
    return seen


@pytest.fixture(scope="module", params=SCENARIOS)
def scenario(request, build_root, tmp_path_factory):
    name = request.param
    system = cosim.load(name)
    ssp = system.export(tmp_path_factory.mktemp("ssp") / f"{name}.ssp")
    desc = read_ssp(ssp)
    stop = desc.stop_time
    gs, error = _simulate(cosim.load(ssp), stop, "gauss-seidel")
    assert error is None, error
    jacobi, jacobi_error = _simulate(cosim.load(ssp), stop, "jacobi")
    sampled = {c.name for c in desc.components if read_model_description(str(c.path)).modelExchange is None}
    return Scenario(name, ssp, stop, gs, jacobi, jacobi_error, desc, sampled, _downstream(desc, sampled))


def _rates(figures) -> str:
    return "/".join(f"{100 * figures[k]:.0f}" for k in DETECTION) + " %"


def _engine_and_ours(engine, scn, record_property):
    """Name the cell, run the archive to its end in ``engine``: (its results, our Jacobi rows)."""
    tool = {"libcosim": "libcosim", "ecos": "Ecos", "fmpy.ssp": "fmpy.ssp"}[engine]
    cell(record_property, tool, f"{scn.name}.ssp")
    if engine == "fmpy.ssp":
        res = foreign.run_fmpy_ssp(scn.ssp, STEP, scn.stop)
    else:
        res = foreign.run(engine, scn.ssp, STEP, scn.stop, timeout=300)
    assert res.complete, f"{engine} stopped early on {scn.name}: {res.error}"
    assert len(res) == round(scn.stop / STEP)
    assert scn.jacobi_error is None, scn.jacobi_error
    return res, engine_rows(scn.jacobi)


def test_libcosim_reproduces_our_jacobi_run_exactly(scenario, record_property):
    scn = scenario
    lc, ours = _engine_and_ours("libcosim", scn, record_property)
    assert lc.columns and set(lc.columns) <= set(ours.columns)
    for c in lc.columns:
        np.testing.assert_array_equal(lc[c], ours[c], err_msg=c)
    figures = headline(lc, scn.stop)
    assert figures == headline(ours, scn.stop)
    note = "= our Jacobi run, bit for bit"
    if "detection" in figures:
        note += f"; det/FA/iso {_rates(figures)}"
    cell(record_property, "libcosim", f"{scn.name}.ssp", note)


def ecos_reevaluation(scn, comp_name, jacobi: Results, rows):
    """A component's feedthrough outputs as Ecos shows them, from our Jacobi run.

    The FMU (model exchange) evaluated at the state and the inputs of our Jacobi
    rows ``rows``; returns ``{column: values}``.
    """
    comp = scn.component(comp_name)
    md = read_model_description(str(comp.path))
    states = [u.variable.derivative.name for u in md.derivatives]
    feeds = {c.end_connector: c for c in scn.desc.connections if c.end_element == comp_name}
    params = {k: v for b in comp.bindings for k, v in (b.values or {}).items()}
    outs = [u.variable.name for u in md.outputs if u.dependencies and any(
        d.causality == "input" for d in u.dependencies)]
    out = {f"{comp_name}.{o}": [] for o in outs}
    if not outs:
        return out
    with harness(comp.path, kind="ME") as h:
        h.fmu.setupExperiment(startTime=0.0)
        h.fmu.enterInitializationMode()
        h.set_values(params)
        h.fmu.exitInitializationMode()
        h.fmu.enterContinuousTimeMode()
        for k in rows:
            h.fmu.setTime(float(jacobi.time[k]))
            if states:
                x = [jacobi[f"{comp_name}.{s}"][k] for s in states]
                h.fmu.setContinuousStates((ctypes.c_double * len(x))(*x), len(x))
            for name, c in feeds.items():
                value = jacobi[f"{c.start_element}.{c.start_connector}"][k]
                value = value * (1.0 if c.factor is None else c.factor) + (c.offset or 0.0)
                h.set_values({name: value})
            for o, v in zip(outs, h.get(*outs)):
                out[f"{comp_name}.{o}"].append(v)
    return {c: np.asarray(v, float) for c, v in out.items()}


def test_ecos_reproduces_our_runs(scenario, record_property):
    scn = scenario
    ec, ours = _engine_and_ours("ecos", scn, record_property)
    # 1. components not fed by a sampled block: Jacobi's dynamics, feedthrough outputs re-evaluated
    worst = 0.0
    rows = np.arange(0, len(ec), 97)
    for comp in scn.desc.components:
        if comp.name in scn.fed_by_sampled:
            continue
        again = ecos_reevaluation(scn, comp.name, ours, rows)
        for c in [c for c in ec.columns if c.startswith(comp.name + ".")]:
            got, want = (ec[c][rows], again[c]) if c in again else (ec[c], ours[c])
            got, want = np.asarray(got, float), np.asarray(want, float)
            d = float(np.max(np.abs(got - want) / (1 + np.abs(want))))
            assert d <= ECOS_TOL, f"{c}: Ecos differs from ours by {d:.3g}"
            worst = max(worst, d)
    # 2. headline figures
    base_rate = _sampled_at_base_step(scn)
    theirs = headline(ec, scn.stop)
    _assert_ecos_headline(theirs, headline(ours, scn.stop), headline(engine_rows(scn.gs), scn.stop),
                          scn, base_rate)
    for seed in ECOS_MORE_SEEDS.get(scn.name, ()):
        _assert_ecos_headline_on_seed(scn, seed, base_rate)
    note = f"= our Jacobi run to {fmt(worst)}" + (" outside the sampled blocks" if scn.sampled else "")
    if "detection" in theirs:
        note += f"; det/FA/iso {_rates(theirs)}" + (" = ours (Jacobi)" if base_rate else
                                                     f" (ours, GS: {_rates(headline(engine_rows(scn.gs), scn.stop))})")
    cell(record_property, "Ecos", f"{scn.name}.ssp", note)


def _sampled_at_base_step(scn) -> bool:
    """Every sampled block exchanges at the base step (Ecos then steps it as our Jacobi master)."""
    return all(scn.component(n).step_size in (None, STEP) for n in scn.sampled)


def _assert_ecos_headline(theirs, jac, gs, scn, base_rate, seed=None):
    plant_exact = base_rate or "plant" not in scn.fed_by_sampled
    for k in TRACKING:
        bound = ECOS_TOL if plant_exact else max(TRACKING_BOUND_DEG, TRACKING_BOUND_REL * abs(jac[k]))
        assert abs(theirs[k] - jac[k]) <= bound, (seed, k, theirs[k], jac[k])
    for k in DETECTION:
        if k in theirs:
            ref, bound = (jac, ECOS_TOL) if base_rate else (gs, DETECTION_BOUND)
            assert abs(theirs[k] - ref[k]) <= bound, (seed, k, theirs[k], ref[k])


def _assert_ecos_headline_on_seed(scn, seed, base_rate):
    """The scenario with sensor seed ``seed``, exported afresh: Ecos's headline figures as ours."""
    ssp = cosim.load(scn.name).set("sensors.seed", seed).export(scn.ssp.parent / f"{scn.name}_{seed}.ssp")
    runs = {}
    for algorithm in ("gauss-seidel", "jacobi"):
        res, error = _simulate(cosim.load(ssp), scn.stop, algorithm)
        assert error is None, error
        runs[algorithm] = headline(engine_rows(res), scn.stop)
    ec = foreign.run("ecos", ssp, STEP, scn.stop, timeout=300)
    assert ec.complete, f"ecos stopped early on {scn.name} (seed {seed}): {ec.error}"
    _assert_ecos_headline(headline(ec, scn.stop), runs["jacobi"], runs["gauss-seidel"], scn, base_rate, seed)


def _controller_fed_by_sampled(scn) -> bool:
    return "controller" in scn.fed_by_sampled


def test_fmpy_ssp_needs_the_bindings_passed_and_then_tracks_like_our_jacobi_run(scenario,
                                                                               record_property):
    """Tracking as our Jacobi run once the bindings are passed; a loop closed through a sampled block
    meets fmpy.ssp's zero start instead (:func:`_fmpy_ssp_zero_start_reaches_a_sampled_loop`)."""
    scn = scenario
    if _controller_fed_by_sampled(scn):
        return _fmpy_ssp_zero_start_reaches_a_sampled_loop(scn, record_property)
    with_bindings, ours = _engine_and_ours("fmpy.ssp", scn, record_property)
    theirs, jac = headline(with_bindings, scn.stop), headline(ours, scn.stop)
    worst = max(abs(theirs[k] - jac[k]) for k in TRACKING)
    assert worst <= FMPY_SSP_TRACKING_DEG, (theirs, jac)
    # what a user sees without them: every shipped scenario starts the plant by binding q0
    plain = foreign.run_fmpy_ssp(scn.ssp, STEP, 0.2, bindings=False)
    off = float(np.max(np.abs(plain["plant.q[1]"] - engine_rows(scn.jacobi)["plant.q[1]"][:len(plain)])))
    assert off > 0.1, "fmpy.ssp applied the bindings by itself: update docs/INTEROP.md"
    cell(record_property, "fmpy.ssp", f"{scn.name}.ssp",
         f"ignores bindings (q1 {off:.2f} rad off); with them passed, tracking = our Jacobi run to "
         f"{worst:.0e} deg")


def _fmpy_ssp_zero_start_reaches_a_sampled_loop(scn, record_property):
    """fmpy.ssp starts every connector at 0: a sampled sensor's first sample holds q = 0.

    A documented limitation (docs/INTEROP.md): in a loop closed through a sampled
    block, that sample is what the controller sees for the first sample period,
    a 0.7 rad step the shipped controllers do not survive. Checked here: the cause
    (the first sample is the zero start, ours is the plant's position), and that the
    run then ends or stops with the plant's NaN state reported as a Discard, never
    another failure.
    """
    cell(record_property, "fmpy.ssp", f"{scn.name}.ssp")
    first = foreign.run_fmpy_ssp(scn.ssp, STEP, 2 * STEP)
    ours = engine_rows(scn.jacobi)
    zero, real = abs(first["sensors.z[1]"][0]), abs(ours["sensors.z[1]"][0])
    assert zero < 0.05 < real, (zero, real)
    try:
        res = foreign.run_fmpy_ssp(scn.ssp, STEP, scn.stop)
    except foreign.EngineError as exc:
        assert "discard" in str(exc), str(exc)
        outcome = "then a state becomes NaN and the step returns fmi2Discard"
    else:
        theirs, jac = headline(res, scn.stop), headline(ours, scn.stop)
        outcome = "runs to the end; RMS e1/e2 {:.2f}/{:.2f} deg (ours, Jacobi {:.2f}/{:.2f})".format(
            theirs["rms e1"], theirs["rms e2"], jac["rms e1"], jac["rms e2"])
    cell(record_property, "fmpy.ssp", f"{scn.name}.ssp",
         f"limitation: every connector starts at 0, the sensors' first sample holds z1 = {zero:.3f} rad "
         f"(ours {real:.3f}); {outcome}")

