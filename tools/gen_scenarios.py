"""Regenerate the shipped scenario files ``cosim/scenarios/<name>.ssd``.

Run ``python tools/gen_scenarios.py`` after changing a block's defaults: the
numbers written into the scenarios are *derived* here, never typed:

- "start at desired": ``plant.q0 = qd(0)``, ``plant.dq0 = dqd(0)``, evaluated
  with the trajectory block's own output function at t = 0 and its default
  parameters (cosim/ itself never imports models/);
- the adaptive scenario's ``theta0`` is ``models.arm.theta(m1=0.8, m2=0.4, l1, l2)``;
- the fdi scenarios' fault windows are ``round(k * 628 / 6)`` samples of
  ``Ts = 10 ms``: faults in periods 1, 3, 5 (1-based, as the paper's "first,
  third and fifth period").

Source URIs are relative (``fmus/arm2dof.fmu``, ``params/nn_theta.ssv``) and
resolve against the build root for shipped scenarios (see cosim.api).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim.ssp import Binding, Component, Connection, SystemDescription, write_ssd  # noqa: E402
from models import arm  # noqa: E402
from models.channels import LAP, LAP_SAMPLES, SAMPLE_PERIOD  # noqa: E402
from models.registry import make_block  # noqa: E402

OUT = ROOT / "cosim" / "scenarios"
#: Step of the trajectory, controller and plant (s); the sampled blocks' period is SAMPLE_PERIOD.
H_FAST, H_SLOW = 0.001, SAMPLE_PERIOD
N_SAMPLES = LAP_SAMPLES


def desired_at_zero():
    """(qd(0), dqd(0)) from the trajectory block with its default parameters."""
    b = make_block("trajectory")
    y = np.array(b.outputs_function(0.0, [], [], [], b.default_vector("p"))).ravel()
    get = lambda n: float(y[b.index("y", n)])  # noqa: E731
    return [get("qd[1]"), get("qd[2]")], [get("dqd[1]"), get("dqd[2]")]


def vec(base, values):
    return {f"{base}[{i}]": float(v) for i, v in enumerate(values, 1)}


def base_system(name, controller_fmu, description, sets, plant_values, controller_values,
                controller_source=None):
    qd_links = [(f"{s}[{i}]", f"{s}[{i}]") for s in ("qd", "dqd", "ddqd") for i in (1, 2)]
    comps = [
        Component("trajectory", "fmus/trajectory.fmu", step_size=H_FAST),
        Component("controller", f"fmus/{controller_fmu}.fmu", step_size=H_FAST),
        Component("plant", "fmus/arm2dof.fmu", step_size=H_FAST),
    ]
    if controller_source:
        comps[1].bindings.append(Binding(source=controller_source))
    if controller_values:
        comps[1].bindings.append(Binding(values=controller_values, name="controller"))
    comps[2].bindings.append(Binding(values=plant_values, name="plant"))
    conns = [Connection("trajectory", a, "controller", b) for a, b in qd_links]
    conns += [Connection("plant", f"{s}[{i}]", "controller", f"{s}[{i}]") for s in ("q", "dq") for i in (1, 2)]
    conns += [Connection("controller", f"tau[{i}]", "plant", f"tau[{i}]") for i in (1, 2)]
    return SystemDescription(name, comps, conns, stop_time=LAP, step_size=H_FAST,
                             description=description, sets=sets)


def fault_values():
    """The paper's fault schedule as sensors-block parameters, and its description."""
    b = [round(k * N_SAMPLES / 6) for k in range(7)]
    plan = [(2, 0.25, 1), (4, 0.5, 3), (6, 1.0, 5)]  # sensor, size, period (1-based)
    values, text = {}, []
    for slot, (sensor, size, period) in enumerate(plan, 1):
        t_on, t_off = b[period - 1] * H_SLOW, b[period] * H_SLOW
        values.update({f"fault[{slot}].sensor": sensor, f"fault[{slot}].kind": 1,
                       f"fault[{slot}].size": size, f"fault[{slot}].t_on": round(t_on, 9),
                       f"fault[{slot}].t_off": round(t_off, 9)})
        text.append(f"sensors: bias {size:g} on sensor {sensor} for t in [{t_on:.2f}, {t_off:.2f}) s "
                    f"(period {period} of 6)")
    values["fault[4].sensor"] = 0
    return values, text


def main():
    qd0, dqd0 = desired_at_zero()
    start = {**vec("q0", qd0), **vec("dq0", dqd0)}
    start_txt = f"plant: q0 = qd(0) = [{qd0[0]:.6g}, {qd0[1]:.6g}] rad, dq0 = dqd(0) = [{dqd0[0]:.6g}, {dqd0[1]:.6g}] rad/s"
    gains = {**vec("Kp", [200, 200]), **vec("Kv", [10, 10])}
    gains_txt = "controller: Kp = [200, 200], Kv = [10, 10]"
    lap = f"run: {LAP} s (one lap), trajectory/controller/plant at {H_FAST * 1e3:g} ms"
    scen = {}
    scen["pd"] = base_system("pd", "pd", "PD control (Kp 200, Kv 10), plant started on the path",
                             [lap, gains_txt, start_txt], start, gains)
    for name, ms, what in (("ct_exact", 1.0, "exact model"), ("ct_mismatch", 0.4, "mass matrix scaled by 0.4")):
        scen[name] = base_system(name, "computed_torque", f"computed torque, {what}, plant started on the path",
                                 [lap, gains_txt, f"controller: mass_scale = {ms}", start_txt], start,
                                 {**gains, "mass_scale": ms})
    th = [float(v) for v in np.array(arm.theta(0.8, 0.4, 1.0, 1.0), dtype=float).ravel()]
    scen["adaptive"] = base_system(
        "adaptive", "adaptive", "adaptive (Slotine-Li) control from theta0 of m1 = 0.8, m2 = 0.4",
        [lap, "controller: theta0 = theta(m1=0.8, m2=0.4, l1=1, l2=1) = "
              f"[{', '.join(f'{v:g}' for v in th)}]", start_txt], start, vec("theta0", th))
    nn_plant = {**vec("q0", [0.95 * v for v in qd0]), **vec("dq0", [0.95 * v for v in dqd0]),
                **vec("d", [1.0, 1.0])}
    nn_txt = [lap, "controller: theta0 from params/nn_theta.ssv in the build root (`armcosim where`; "
              "offline RLS, `armcosim train`)",
              "plant: q0, dq0 = 95 % of qd(0), dqd(0); disturbance input d = [1, 1] N.m "
              "(start value of the unconnected input d, set by a parameter binding)"]

    def nn(name, description, extra_sets=()):
        return base_system(name, "adaptive", description, nn_txt + list(extra_sets), nn_plant, {},
                           controller_source="params/nn_theta.ssv")

    scen["nn"] = nn("nn", "the paper's neural network: adaptive block with RLS-trained theta, "
                          "95 % initial state, 1 N.m disturbance")
    faults, fault_txt = fault_values()

    def with_fdi(desc, fdi_fmu, params, closed_loop=False):
        # In the closed loop the sampled blocks exchange at the loop's 1 ms (they still sample
        # at Ts = 10 ms): under a Jacobi master every connection is one communication step
        # late, and at a 10 ms exchange plant -> sensors -> fdi -> controller picks up 20 ms
        # of delay, which destabilises the loop; at 1 ms it is 2 ms (Gauss-Seidel unchanged).
        exchange = H_FAST if closed_loop else H_SLOW
        desc.components.append(Component("sensors", "fmus/sensors.fmu", step_size=exchange,
                                         bindings=[Binding(values=faults, name="faults")]))
        desc.components.append(Component("fdi", f"fmus/{fdi_fmu}.fmu", step_size=exchange,
                                         bindings=[Binding(source=f"params/{params}.ssv")]))
        for s, base in (("q", 0), ("dq", 2), ("ddq", 4)):
            for i in (1, 2):
                desc.connections.append(Connection("plant", f"{s}[{i}]", "sensors", f"{s}[{i}]",
                                                   break_loop=closed_loop and s == "ddq"))
        desc.connections += [Connection("sensors", f"z[{i}]", "fdi", f"z[{i}]") for i in range(1, 7)]
        if fdi_fmu == "fdi_model":
            desc.connections += [Connection("controller", f"tau[{i}]", "fdi", f"tau[{i}]", break_loop=closed_loop)
                                 for i in (1, 2)]
        desc.sets += [f"sensors and fdi sample at {H_SLOW * 1e3:g} ms (Ts) and exchange every "
                      f"{exchange * 1e3:g} ms", *fault_txt,
                      f"fdi: {fdi_fmu}, fitted parameters from params/{params}.ssv in the build root "
                      f"(`armcosim where`; `armcosim fit-fdi`)"]
        if closed_loop:
            desc.connections = [c for c in desc.connections
                                if not (c.start_element == "plant" and c.end_element == "controller")]
            desc.connections += [Connection("fdi", f"zhat[{z}]", "controller", f"{s}[{i}]")
                                 for z, (s, i) in enumerate([("q", 1), ("q", 2), ("dq", 1), ("dq", 2)], 1)]
            desc.sets += ["controller: q, dq fed by fdi.zhat[1..4] (accommodated measurements)",
                          "loop breaks (BreakLoop: the sensor sees the acceleration, and fdi the torque, held "
                          "over the previous interval): plant.ddq -> sensors.ddq, controller.tau -> fdi.tau"]
        return desc

    scen["fdi_paper"] = with_fdi(nn("fdi_paper", "nn + sensors + PCA detector (fdi_pca), bias faults on "
                                                 "sensors 2, 4, 6 in periods 1, 3, 5"), "fdi_pca", "fdi_pca")
    scen["fdi_model"] = with_fdi(nn("fdi_model", "as fdi_paper with the model-based detector (fdi_model)"),
                                 "fdi_model", "fdi_model")
    scen["fdi_closed_loop"] = with_fdi(nn("fdi_closed_loop", "nn + sensors + fdi_model, controller fed by the "
                                                             "accommodated zhat, same faults"),
                                       "fdi_model", "fdi_model", closed_loop=True)
    OUT.mkdir(parents=True, exist_ok=True)
    lines = ["# Shipped scenarios (generated by tools/gen_scenarios.py; do not edit)", "",
             "Each `<name>.ssd` is an SSP 1.0 system. Relative `source` URIs (`fmus/<block>.fmu`,",
             "`params/<set>.ssv`) resolve against the build root (`armcosim where`);",
             "a missing file is made through the `armcosim.artifacts` entry point `ensure`.",
             "Component steps are OSP `StepSizeHint` annotations; the base step is the",
             "`FixedStepAlgorithm` annotation of `DefaultExperiment`. An input's start value (the",
             "plant's disturbance `d`) is set by a parameter binding naming the input.", ""]
    for name, desc in scen.items():
        write_ssd(desc, OUT / f"{name}.ssd")
        print(OUT / f"{name}.ssd")
        lines += [f"## {name}", "", desc.description, ""] + [f"- {item}" for item in desc.sets] + [""]
    (OUT / "README.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
