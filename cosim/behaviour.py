"""Behavioural checks: an FMU in its slot of a shipped scenario, run by our master.

One function per slot, ``check(fmu, contract) -> Outcome``; the tolerances
and their reasons are data in :mod:`cosim.contracts` (``Slot.behaviour``).
Every run goes through :meth:`cosim.api.System.use`, so the FMU is bound,
connected and stepped exactly as ``armcosim run SCENARIO --use SLOT=FMU``
would. ``Outcome.data`` is the run's numbers (what the determinism check
compares bit for bit between two runs).

Run in the child process of :mod:`cosim.check_block`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CosimError

_SIGMA = np.array([1e-3, 1e-3, 5e-3, 5e-3, 5e-2, 5e-2])   # the sensors' default noise std (spec)
_TRUE = ["plant.q[1]", "plant.q[2]", "plant.dq[1]", "plant.dq[2]", "plant.ddq[1]", "plant.ddq[2]"]


@dataclass
class Outcome:
    status: str
    message: str
    data: list = field(default_factory=list)


def _load(scenario, slot_name, fmu):
    """``(System, notes)``: ``scenario`` with ``slot_name`` running ``fmu``."""
    from . import api

    system = api.load(scenario)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", api.SwapWarning)
        system.use(slot_name, fmu)
    return system, [str(w.message) for w in caught if issubclass(w.category, api.SwapWarning)]


def _run(system, **kw):
    return system.simulate(progress=False, timing=False, **kw)


def _fingerprint(*results) -> list:
    return [np.column_stack([r.time, r.data]) for r in results]


def _deg(x):
    return float(np.degrees(x))


def controller(fmu, contract) -> Outcome:
    from . import api

    scen = contract.behaviour.scenarios[0]
    system, notes = _load(scen, "controller", fmu)
    res = _run(system)
    shipped = api.load(scen)
    ours = _run(shipped)
    ours_name = shipped.loaded.components[shipped.loaded.index("controller")].fmu.name
    limit = contract.behaviour.tolerance("max_error")
    err = [np.max(np.abs(res[f"trajectory.qd[{i}]"] - res[f"plant.q[{i}]"])) for i in (1, 2)]
    ref = [np.max(np.abs(ours[f"trajectory.qd[{i}]"] - ours[f"plant.q[{i}]"])) for i in (1, 2)]
    text = (f"{scen}: max |qd - q| = {_deg(err[0]):.3g} / {_deg(err[1]):.3g} deg over the lap (limit "
            f"{limit:g} deg; the shipped {ours_name}: "
            f"{_deg(ref[0]):.3g} / {_deg(ref[1]):.3g} deg)")
    ok = all(np.degrees(e) <= limit for e in err)
    return Outcome("pass" if ok else "fail", text + _notes(notes), _fingerprint(res))


def plant(fmu, contract) -> Outcome:
    from . import api
    from .ssp import Binding, Component, SystemDescription
    from .system import load_system

    b = contract.behaviour
    scen = b.scenarios[0]
    ours = _run(api.load(scen))
    ref_sys = api.load(scen)
    lc = ref_sys.loaded.components[ref_sys.loaded.index("plant")]
    horizon = b.tolerance("horizon")
    n = int(np.searchsorted(ours.time, horizon - 1e-12)) + 1
    desc = SystemDescription("plant_check", [Component("plant", str(Path(fmu).resolve()), step_size=ours.meta["step"],
                                                       bindings=[Binding(values=dict(lc.starts))])],
                             [], stop_time=float(ours.time[n - 1]), step_size=ours.meta["step"],
                             origin=f"plant check of {Path(fmu).name}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        system = _bind_known(api, load_system, desc, lc, fmu)
    notes = [str(w.message) for w in caught]
    for k in range(n - 1):
        for i in (1, 2):
            system.override(float(ours.time[k]), f"plant.tau[{i}]", float(ours[f"controller.tau[{i}]"][k]))
    res = _run(system)
    dq = max(np.max(np.abs(res[f"plant.q[{i}]"] - ours[f"plant.q[{i}]"][:n])) for i in (1, 2))
    ddq = max(np.max(np.abs(res[f"plant.dq[{i}]"] - ours[f"plant.dq[{i}]"][:n])) for i in (1, 2))
    tq, tdq = b.tolerance("q"), b.tolerance("dq")
    ok = dq <= tq and ddq <= tdq
    text = (f"open loop under the torques of the {scen} scenario, {horizon:g} s from its initial state: "
            f"max |q - q_ours| = {dq:.3g} rad (limit {tq:g}), max |dq - dq_ours| = {ddq:.3g} rad/s (limit {tdq:g})")
    return Outcome("pass" if ok else "fail", text + _notes(notes), _fingerprint(res))


def _bind_known(api, load_system, desc, lc, fmu):
    """A one-plant System with the scenario's plant bindings it can take (the rest reported)."""
    from .fmu_file import read_fmu
    from .contracts import fold_names

    md, _ = read_fmu(fmu)
    values = desc.components[0].bindings[0].values
    lost = [k for k in values if k not in md.by_name]
    for k in lost:
        del values[k]
    for group in fold_names(lost):
        warnings.warn(f"plant: {Path(fmu).name} has no parameter {group}: the scenario's value is not applied")
    return api.System(load_system(desc, slots={"plant": "plant"}))


def trajectory(fmu, contract) -> Outcome:
    from . import api

    b = contract.behaviour
    scen = b.scenarios[0]
    system, notes = _load(scen, "trajectory", fmu)
    res = _run(system)
    ours = _run(api.load(scen))
    h = res.meta["step"]
    worst = 0.0
    for base, der in (("qd", "dqd"), ("dqd", "ddqd")):
        for i in (1, 2):
            x, dx = res[f"trajectory.{base}[{i}]"], res[f"trajectory.{der}[{i}]"]
            central = (x[2:] - x[:-2]) / (2 * h)
            worst = max(worst, float(np.max(np.abs(central - dx[1:-1])) / max(1.0, np.max(np.abs(dx)))))
    same = max(float(np.max(np.abs(res[f"trajectory.qd[{i}]"] - ours[f"trajectory.qd[{i}]"]))) for i in (1, 2))
    tol, tol_same = b.tolerance("derivative"), b.tolerance("same_path")
    text = (f"{scen}: dqd, ddqd match central differences of qd, dqd to {worst:.2g} (relative; limit {tol:g}); "
            f"max |qd - qd_ours| = {same:.3g} rad")
    if worst > tol:
        return Outcome("fail", text + _notes(notes), _fingerprint(res))
    if same > tol_same:
        return Outcome("warn", text + f" > {tol_same:g}: a different path from ours (the scenarios' initial "
                                      "states are computed from ours)" + _notes(notes), _fingerprint(res))
    return Outcome("pass", text + _notes(notes), _fingerprint(res))


def _fault_plan(system):
    """[(channel, kind, size, t_on, t_off)] of the sensors' bound fault slots."""
    plan = []
    for k in range(1, 5):
        get = lambda f: system.start_value(f"sensors.fault[{k}].{f}")  # noqa: B023, E731
        try:
            ch = int(get("sensor") or 0)
        except CosimError:
            continue
        if ch:
            plan.append((ch, int(get("kind")), float(get("size")), float(get("t_on")), float(get("t_off"))))
    return plan


def sensors(fmu, contract) -> Outcome:
    from . import api

    b = contract.behaviour
    scen = b.scenarios[0]
    plan = _fault_plan(api.load(scen))
    system, notes = _load(scen, "sensors", fmu)
    k = round(contract.step / system.loaded.description.step_size)
    res = _run(system, record_every=k)
    z = np.column_stack([res[f"sensors.z[{c}]"] for c in range(1, 7)])
    true = np.column_stack([res[n] for n in _TRUE])
    resid = z - true
    t = res.time
    faulty = np.zeros_like(resid, dtype=bool)
    for ch, _, _, on, off in plan:
        faulty[(t >= on - 1e-9) & (t < off - 1e-9), ch - 1] = True
    rms = np.sqrt([np.mean(resid[~faulty[:, c], c] ** 2) for c in range(6)]) / _SIGMA
    limit = b.tolerance("noise_rms")
    msgs = [f"{scen}: residual RMS z - [q, dq, ddq] off the faults = "
            + ", ".join(f"{r:.2g}" for r in rms) + f" x spec sigma (limit {limit:g})"]
    status = "pass" if np.all(rms <= limit) else "fail"
    has_faults = all(f"fault[{i}].size" in system.variables("sensors") for i in range(1, 5))
    if not has_faults:
        msgs.append("no fault[i].* parameters: faults cannot be injected, the fdi scenarios see none")
        status = "warn" if status == "pass" else status
    else:
        rel = b.tolerance("fault_size")
        for ch, kind, size, on, off in plan:
            w = (t >= on - 1e-9) & (t < off - 1e-9)
            if kind != 1:
                continue
            mean = float(np.mean(resid[w, ch - 1]))
            msgs.append(f"bias {size:g} on z[{ch}] in [{on:g}, {off:g}) s seen as {mean:.3g}")
            if abs(mean - size) > rel * abs(size):
                status = "fail"
                msgs[-1] += f" (more than {rel:.0%} off)"
    return Outcome(status, "; ".join(msgs) + _notes(notes), _fingerprint(res))


def fdi(fmu, contract) -> Outcome:
    b = contract.behaviour
    for scen in b.scenarios:
        system, notes = _load(scen, "fdi", fmu)
        if scen == b.scenarios[-1] or not any("dropped" in n for n in notes):
            break
    k = round(contract.step / system.loaded.description.step_size)
    res = _run(system, record_every=k)
    free_sys = system.copy()
    for i in range(1, 5):
        free_sys.set(f"sensors.fault[{i}].sensor", 0)
    free = _run(free_sys, record_every=k)
    t, alarm = res.time, res["fdi.alarm"] > 0
    active = np.zeros(len(t), bool)
    for c in range(1, 7):
        active |= res[f"sensors.fault_active[{c}]"] > 0
    detection = float(np.mean(alarm[active])) if active.any() else float("nan")
    late = free.time >= b.tolerance("transient")
    false_alarm = float(np.mean(free["fdi.alarm"][late] > 0))
    fa_all = float(np.mean(free["fdi.alarm"] > 0))
    t_det, t_fa = b.tolerance("detection"), b.tolerance("false_alarm")
    parts = [f"{scen}: detection {detection:.3f} of {int(active.sum())} faulty samples (limit >= {t_det:g}), "
             f"false alarms on the fault-free lap {false_alarm:.3f} after {b.tolerance('transient'):g} s "
             f"(limit <= {t_fa:g}; {fa_all:.3f} over the whole lap)"]
    missed = []
    for c in range(1, 7):
        on = res[f"sensors.fault_active[{c}]"] > 0
        if on.any():
            rate = float(np.mean(alarm[on]))
            iso = float(np.mean(res["fdi.sensor"][on & alarm] == c)) if (on & alarm).any() else 0.0
            parts.append(f"z[{c}]: detected {rate:.2f}, isolated {iso:.2f}")
            if rate == 0.0:
                missed.append(f"z[{c}]")
    status = "pass" if detection >= t_det and false_alarm <= t_fa else "fail"
    if status == "pass" and missed:
        status = "warn"
        parts.append(f"never detected: {', '.join(missed)}")
    return Outcome(status, "; ".join(parts) + _notes(notes), _fingerprint(res, free))


def _notes(notes) -> str:
    """The swap notes in a few words: which bindings were not applied, which connections dropped."""
    import re

    unbound = [m.group(1) for n in notes for m in [re.search(r"has no parameter (\S+):", n)] if m]
    dropped = [m.group(1) for n in notes for m in [re.search(r"connection (\S+ -> \S+) dropped", n)] if m]
    other = [n for n in notes if "has no parameter" not in n and " dropped" not in n]
    parts = ([f"scenario bindings the FMU lacks, not applied: {', '.join(unbound)}"] if unbound else []) + \
            ([f"connections dropped: {', '.join(dropped)}"] if dropped else []) + other
    return f" ({'; '.join(parts)})" if parts else ""


CHECKS = {"controller": controller, "plant": plant, "trajectory": trajectory, "sensors": sensors, "fdi": fdi}


def run(slot_name, fmu, contract) -> Outcome:
    """The behavioural check of ``slot_name`` on ``fmu`` (a model error is a fail naming it)."""
    try:
        return CHECKS[slot_name](fmu, contract)
    except CosimError as exc:
        first = str(exc).replace("\n", " ")
        return Outcome("fail", f"in our loop: {first}")
