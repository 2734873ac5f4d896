"""Evaluate the fdi_model detector on simulated closed-loop data (no FMUs needed).

The closed loop is simulated in numpy around the CasADi arm model: the plant's
dynamics (``models.plant.plant_block``) integrated with RK4 at 1 ms, a
controller on the true state tracking the ellipse of SYSTEM.md (semi-axes
1.5 m, 1 m, centred on the base, omega 1 rad/s): by default the nn scenario's
adaptive controller (``models.controllers.adaptive_block`` from
theta = [1 1 1 3 3], adaptation on, reproducing the co-simulation's samples),
optionally an exact computed torque (Kp 200, Kv 10);
the plant started at 95 % of the desired state and disturbed by
``d = [1, 1] N.m`` (the nn scenario's setup, unknown to the detector). The
detector sees the true signals sampled at 10 ms with Gaussian noise and
bias faults added in numpy, and the commanded torque; its block functions
(``update``, ``outputs_function``) are evaluated as the FMU would, vectorised
over runs with ``casadi.Function.map``.

Since the controller is fed the true state (the ``fdi_model`` scenario), the
true trajectory does not depend on noise or faults: one lap is simulated once
and reused for every seed and fault. The ``fdi_closed_loop`` scenario (the
controller fed ``zhat``) is replicated step by step in
:func:`simulate_closed_loop`; ``--cosim`` repeats the 10-sigma test through the
FMUs and the co-simulation master.

Reproduce the report's numbers::

    python benchmarks/eval_fdi_model.py                      # a few minutes
    python benchmarks/eval_fdi_model.py --cosim 5            # also through the FMUs
    python benchmarks/eval_fdi_model.py --quick              # smoke run

Metrics (SYSTEM.md section 3), per faulty channel:
detection rate (alarmed share of faulty samples), isolation accuracy (share of
alarmed faulty samples naming the faulty channel), detection delay (first
alarm after onset, ms; also the first correct isolation), false alarms per
sample on fault-free runs, and the "hangover" (alarms in the 5 samples after a
fault ends, which are not counted as false alarms).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models import arm  # noqa: E402
from models.fdi_model import SIGMA_DEFAULT, calibrate_fdi_model, fdi_model_block, run  # noqa: E402
from models.plant import plant_block  # noqa: E402

TS = 0.01            # detector / sensor sample period (s)
H = 0.001            # plant and controller step (s)
N_LAP = 628          # samples in one lap
#: Fault windows (sample indices, [on, off)): periods 3 and 5 of six equal periods, each
#: followed by a fault-free period. Faults earlier than about 2 s on a position channel are
#: seen less well (the observer without that channel is still pinning the angle from the
#: dynamics, see models.fdi_model): they are reported separately, as EARLY windows.
BOUNDS = [round(k * N_LAP / 6) for k in range(7)]
WINDOWS = [(BOUNDS[2], BOUNDS[3]), (BOUNDS[4], BOUNDS[5])]
EARLY = [(50, BOUNDS[1]), (BOUNDS[1], BOUNDS[2])]


def desired_functions(a=1.5, b=1.0, omega=1.0, l1=1.0, l2=1.0):
    """CasADi function t -> (qd, dqd, ddqd) for the ellipse, elbow branch +acos."""
    t = ca.SX.sym("t")
    x, y = a * ca.cos(omega * t), b * ca.sin(omega * t)
    c2 = (x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2)
    q2 = ca.acos(c2)
    # atan2 of the tip angle is continuous here except at the branch cut; unwrap by
    # writing the tip angle as omega-dependent phase: atan2(b sin, a cos) jumps at pi,
    # so differentiate it symbolically and integrate numerically instead (below).
    q1 = ca.atan2(y, x) - ca.atan2(l2 * ca.sin(q2), l1 + l2 * ca.cos(q2))
    qd = ca.vertcat(q1, q2)
    dqd = ca.jacobian(qd, t)
    ddqd = ca.jacobian(dqd, t)
    return ca.Function("desired", [t], [qd, dqd, ddqd])


def _adaptive_controller(theta0=(1.0, 1.0, 1.0, 3.0, 3.0)):
    """The nn scenario's controller: models.controllers.adaptive_block with theta0 as trained."""
    from models.controllers import adaptive_block
    blk = adaptive_block()
    p = np.array(blk.default_vector("p"))
    for i, v in enumerate(theta0):
        p[blk.index("p", f"theta0[{i + 1}]")] = v
    th, u = ca.SX.sym("th", 5), ca.SX.sym("u", len(blk.inputs))
    y = blk.outputs_function(0, th, ca.DM(0, 1), u, p)
    return ca.Function("adaptive", [th, u], [y[0:2], blk.derivatives(0, th, ca.DM(0, 1), u, p)]), \
        np.array(blk.initial(0, np.zeros(5), ca.DM(0, 1), np.zeros(len(blk.inputs)), p)[0]).ravel()


def simulate_lap(n_samples=N_LAP, d=(1.0, 1.0), start_fraction=0.95, Kp=200.0, Kv=10.0,
                 torque_lag=False, controller="adaptive"):
    """One lap of the closed loop; returns the sampled truth at 10 ms.

    Returns
    -------
    dict
        ``time`` (n), ``q``, ``dq``, ``ddq``, ``tau`` (n x 2) at the sample instants;
        ``controller`` is ``"adaptive"`` (the nn scenario: Slotine-Li from theta = [1 1 1 3 3],
        adaptation on) or ``"ct"`` (exact computed torque, Kp, Kv);
        ``ddq`` is the plant's acceleration under the torque applied at the instant
        (with ``torque_lag``, under the torque of the step before, as a Jacobi
        master at 1 ms delivers it, while ``tau`` is still the new command).
    """
    plant = plant_block()
    p_plant = ca.DM(plant.default_vector("p"))
    desired = desired_functions()
    xs, us = ca.SX.sym("x", 4), ca.SX.sym("u", 4)
    f = ca.Function("f", [xs, us], [plant.derivatives(0, xs, ca.DM(0, 1), us, p_plant)])
    # computed torque with the exact model, on the true state
    qd, dqd, ddqd = ca.SX.sym("qd", 2), ca.SX.sym("dqd", 2), ca.SX.sym("ddqd", 2)
    q, dq = xs[0:2], xs[2:4]
    m = [arm.NOMINAL[k] for k in ("m1", "m2", "l1", "l2")]
    v = ddqd + Kv * (dqd - dq) + Kp * (qd - q)
    ctl = ca.Function("ct", [xs, qd, dqd, ddqd],
                      [arm.inverse_dynamics(q, dq, v, *m, arm.NOMINAL["g"])])
    # an RK4 step of 1 ms with the torque held
    u = ca.vertcat(us)
    k1 = f(xs, u)
    k2 = f(xs + H / 2 * k1, u)
    k3 = f(xs + H / 2 * k2, u)
    k4 = f(xs + H * k3, u)
    step = ca.Function("step", [xs, us], [xs + H / 6 * (k1 + 2 * k2 + 2 * k3 + k4), k1])

    n_steps = n_samples * round(TS / H)
    tgrid = np.arange(n_steps) * H
    des = desired.map(n_steps)(tgrid.reshape(1, -1))
    qd_all, dqd_all, ddqd_all = (np.array(des[i]) for i in range(3))
    qd_all[0] = np.unwrap(qd_all[0])
    x = np.concatenate([start_fraction * qd_all[:, 0], start_fraction * dqd_all[:, 0]])
    dist = np.asarray(d, float)
    out = {k: [] for k in ("time", "q", "dq", "ddq", "tau", "qd")}
    per = round(TS / H)
    tau_prev = None
    if controller == "adaptive":
        adaptive, theta = _adaptive_controller()
    for n in range(n_steps):
        if controller == "adaptive":
            uc = np.concatenate([qd_all[:, n], dqd_all[:, n], ddqd_all[:, n], x[0:2], x[2:4]])
            tau, dtheta = (np.array(v).ravel() for v in adaptive(theta, uc))
            theta = theta + H * dtheta
        else:
            tau = np.array(ctl(x, qd_all[:, n], dqd_all[:, n], ddqd_all[:, n])).ravel()
        x_next, xdot = step(x, np.concatenate([tau, dist]))
        if n % per == 0:
            if torque_lag and tau_prev is not None:
                xdot = f(x, np.concatenate([tau_prev, dist]))
            out["time"].append(tgrid[n])
            out["q"].append(x[0:2].copy())
            out["dq"].append(x[2:4].copy())
            out["ddq"].append(np.array(xdot).ravel()[2:4])
            out["tau"].append(tau)
            out["qd"].append(qd_all[:, n])
        x = np.array(x_next).ravel()
        tau_prev = tau
    return {k: np.array(v) for k, v in out.items()}


def measure(truth, rng, sigma=SIGMA_DEFAULT, faults=()):
    """Noisy channels ``z`` (n x 6) and the truth mask (n x 6).

    ``faults`` is a sequence of ``(channel 0..5, size, k_on, k_off)`` biases.
    """
    clean = np.hstack([truth["q"], truth["dq"], truth["ddq"]])
    z = clean + rng.standard_normal(clean.shape) * np.asarray(sigma)
    active = np.zeros(clean.shape, bool)
    for c, size, k_on, k_off in faults:
        z[k_on:k_off, c] += size
        active[k_on:k_off, c] = True
    return z, active


def run_detector(block, Z, TAU, params=None):
    """Run the detector over R runs at once (see :func:`models.fdi_model.run`)."""
    return run(block, Z, TAU, params, TS)


def fault_metrics(res, channel, windows):
    """Detection, isolation, delays and hangover for bias runs on one channel."""
    alarm, sensor = res["alarm"], res["sensor"]
    faulty = np.zeros(alarm.shape[1], bool)
    for on, off in windows:
        faulty[on:off] = True
    a = alarm[:, faulty]
    s = sensor[:, faulty]
    detected = a.mean()
    isolated = (s[a] == channel + 1).mean() if a.any() else float("nan")
    delays, iso_delays, hang = [], [], []
    for on, off in windows:
        for r in range(alarm.shape[0]):
            hits = np.flatnonzero(alarm[r, on:off])
            delays.append(hits[0] * TS * 1e3 if hits.size else np.inf)
            good = np.flatnonzero(sensor[r, on:off] == channel + 1)
            iso_delays.append(good[0] * TS * 1e3 if good.size else np.inf)
        if off < alarm.shape[1]:
            hang.append(alarm[:, off:off + 5].mean())
    return {"detection": float(detected), "isolation": float(isolated),
            "delay_mean_ms": float(np.mean(delays)), "delay_max_ms": float(np.max(delays)),
            "isolation_delay_max_ms": float(np.max(iso_delays)),
            "hangover": float(np.mean(hang)) if hang else 0.0}


#: The fdi_paper / fdi_model scenarios' faults: sensor 2 (0.25 rad), 4 (0.5 rad/s), 6 (1 rad/s2)
#: in periods 1, 3, 5 (1-based) of the lap, as (channel 0..5, size, k_on, k_off).
PAPER_FAULTS = [(1, 0.25, BOUNDS[0], BOUNDS[1]), (3, 0.5, BOUNDS[2], BOUNDS[3]),
                (5, 1.0, BOUNDS[4], BOUNDS[5])]


def mixed_metrics(res, active):
    """Per-sample rates for runs with several faults; truth from the mask (R, n, 6)."""
    alarm, sensor = res["alarm"], res["sensor"]
    faulty = active.any(axis=2)
    truth = np.where(faulty, active.argmax(axis=2) + 1, 0)
    hit = alarm & faulty
    out = {"detection": float(alarm[faulty].mean()),
           "isolation": float((sensor[hit] == truth[hit]).mean()) if hit.any() else float("nan"),
           "false_alarms": float(alarm[~faulty].mean())}
    per = {}
    for c in range(6):
        m = active[:, :, c]
        if m.any():
            h = alarm & m
            per[c + 1] = {"detection": float(alarm[m].mean()),
                          "isolation": float((sensor[h] == c + 1).mean()) if h.any() else float("nan")}
    out["per_channel"] = per
    return out


def records_from(truth, Z):
    """Fault-free runs as the record dicts calibrate_fdi_model takes."""
    recs = []
    for z in Z:
        r = {"time": truth["time"]}
        for i in range(6):
            r[f"sensors.z[{i + 1}]"] = z[:, i]
        for i in range(2):
            r[f"controller.tau[{i + 1}]"] = truth["tau"][:, i]
        recs.append(r)
    return recs


def cosim_check(seeds=3, channels=range(6), size=10.0, window=(2.09, 3.14)):
    """The same 10-sigma test through the FMUs: the shipped ``fdi_model`` scenario run by
    the co-simulation master (sensors.fmu injects the bias, fdi_model.fmu detects), with
    the scenario's own faults replaced by one bias in ``window`` (s).

    Needs the FMU toolchain and the master (``cosim``); FMUs and parameter sets come
    from ``build/`` (``ARMCOSIM_BUILD``), made on demand. Returns ``{channel: metrics}``
    and the false-alarm rate of as many fault-free runs.
    """
    import cosim
    out = {}

    def sampled(res):
        t = res["time"]
        rows = np.abs(t / TS - np.round(t / TS)) < 1e-6
        return ({"alarm": res["fdi.alarm"][rows][None].astype(bool),
                 "sensor": res["fdi.sensor"][rows][None].astype(int)},
                np.column_stack([res[f"sensors.fault_active[{i}]"][rows] for i in range(1, 7)]))

    for c in channels:
        runs = []
        for seed in range(1, seeds + 1):
            system = cosim.load("fdi_model")
            for i in range(1, 5):
                system.set(f"sensors.fault[{i}].sensor", 0)
            system.set("sensors.seed", seed)
            system.set("sensors.fault[1].sensor", c + 1)
            system.set("sensors.fault[1].kind", 1)
            system.set("sensors.fault[1].size", size * SIGMA_DEFAULT[c])
            system.set("sensors.fault[1].t_on", window[0])
            system.set("sensors.fault[1].t_off", window[1])
            runs.append(sampled(system.simulate(stop_time=6.28)))
        res = {k: np.vstack([r[0][k] for r in runs]) for k in ("alarm", "sensor")}
        active = runs[0][1][:, c] > 0.5
        on, off = np.flatnonzero(active)[0], np.flatnonzero(active)[-1] + 1
        out[c + 1] = fault_metrics(res, c, [(on, off)])
    free = []
    for seed in range(1, seeds + 1):
        system = cosim.load("fdi_model")
        for i in range(1, 5):
            system.set(f"sensors.fault[{i}].sensor", 0)
        system.set("sensors.seed", 100 + seed)
        free.append(sampled(system.simulate(stop_time=6.28))[0]["alarm"])
    return out, float(np.mean(free))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="noise seeds per 10-sigma channel run")
    ap.add_argument("--free", type=int, default=50, help="fault-free runs for the false-alarm rate")
    ap.add_argument("--curve-seeds", type=int, default=5, help="seeds per point of the size curve")
    ap.add_argument("--sizes", default="1,2,3,4,5,6,8,10,15,20", help="fault sizes (noise stds)")
    ap.add_argument("--calibrate", type=int, default=10,
                    help="fault-free runs (other seeds) for calibrate_fdi_model; 0 = defaults")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="override a detector parameter")
    ap.add_argument("--controller", choices=("adaptive", "ct"), default="adaptive",
                    help="closed loop of the harness: the nn scenario's adaptive controller "
                         "(default) or an exact computed torque")
    ap.add_argument("--torque-lag", action="store_true",
                    help="the plant's sampled acceleration under the torque of 1 ms before "
                         "(as a Jacobi master delivers it)")
    ap.add_argument("--closed-loop", type=int, default=5, metavar="SEEDS",
                    help="runs of the fdi_closed_loop replica (controller fed zhat) with the "
                         "scenario's faults; 0 = skip")
    ap.add_argument("--quick", action="store_true", help="few seeds (smoke run)")
    ap.add_argument("--out", type=Path, help="write the numbers as JSON here")
    ap.add_argument("--cosim", type=int, default=0, metavar="SEEDS",
                    help="also run the 10-sigma test through the FMUs and the master, "
                         "with this many seeds per channel (needs fmu/ and cosim/)")
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds, args.free, args.curve_seeds, args.calibrate, args.closed_loop = 4, 10, 2, 4, 1
    sigma = np.array(SIGMA_DEFAULT)
    t0 = time.time()
    truth = simulate_lap(controller=args.controller, torque_lag=args.torque_lag)
    block = fdi_model_block()
    print(f"lap simulated in {time.time() - t0:.1f} s; "
          f"final error qd - q = {np.degrees(truth['qd'][-1] - truth['q'][-1])} deg")

    params = dict(kv.split("=") for kv in args.set)
    params = {k: float(v) for k, v in params.items()}
    if args.calibrate:
        rng = np.random.default_rng(10_000)
        Zc = np.stack([measure(truth, rng)[0] for _ in range(args.calibrate)])
        cal = calibrate_fdi_model(records_from(truth, Zc), base=params)
        print("calibration:", {k: round(v, 4) for k, v in cal.items()})
        params.update(cal)

    report = {"params": params}
    # false alarms on fault-free runs
    rng = np.random.default_rng(1)
    Z = np.stack([measure(truth, rng)[0] for _ in range(args.free)])
    res = run_detector(block, Z, truth["tau"], params)
    far = res["alarm"].mean()
    report["far"] = float(far)
    report["far_samples"] = int(res["alarm"].size)
    print(f"false alarms per sample (fault-free, {args.free} runs x {N_LAP}): {far:.2e} "
          f"(nominal alpha {params.get('alpha', block.parameters[block.index('p', 'alpha')].start):g}); "
          f"T_limit {res['T_limit']:.2f}")

    # 10 sigma on each channel
    report["ten_sigma"] = {}
    print(f"\nbias 10 sigma, faults in samples {WINDOWS}, {args.seeds} seeds")
    print("channel  detect  isolate  delay_mean  delay_max  iso_delay_max  hangover")
    for c in range(6):
        Z = np.stack([measure(truth, rng, faults=[(c, 10 * sigma[c], on, off) for on, off in WINDOWS])[0]
                      for _ in range(args.seeds)])
        m = fault_metrics(run_detector(block, Z, truth["tau"], params), c, WINDOWS)
        report["ten_sigma"][c + 1] = m
        print(f"z[{c + 1}]    {m['detection']:7.4f} {m['isolation']:8.4f} {m['delay_mean_ms']:9.1f} ms"
              f" {m['delay_max_ms']:7.0f} ms {m['isolation_delay_max_ms']:10.0f} ms {m['hangover']:8.3f}")

    # faults in the first two seconds, one window per run
    report["early"] = {}
    print(f"\nbias 10 sigma in the first two seconds, {args.seeds} seeds per window: detection "
          "(isolation)")
    print("channel  " + "  ".join(f"samples {on}-{off}" for on, off in EARLY))
    for c in range(6):
        row = []
        for on, off in EARLY:
            Z = np.stack([measure(truth, rng, faults=[(c, 10 * sigma[c], on, off)])[0]
                          for _ in range(args.seeds)])
            m = fault_metrics(run_detector(block, Z, truth["tau"], params), c, [(on, off)])
            report["early"].setdefault(c + 1, {})[f"{on}-{off}"] = m
            row.append(f"{m['detection']:.4f} ({m['isolation']:.4f})")
        print(f"z[{c + 1}]     " + "   ".join(row))

    # detection and isolation against fault size
    sizes = [float(s) for s in args.sizes.split(",")]
    report["curve"] = {}
    print(f"\ndetection rate (isolation) against bias size in noise stds, {args.curve_seeds} seeds")
    print("size   " + "".join(f"  z[{c + 1}]          " for c in range(6)))
    for size in sizes:
        row = []
        for c in range(6):
            Z = np.stack([measure(truth, rng, faults=[(c, size * sigma[c], on, off)
                                                      for on, off in WINDOWS])[0]
                          for _ in range(args.curve_seeds)])
            m = fault_metrics(run_detector(block, Z, truth["tau"], params), c, WINDOWS)
            report["curve"].setdefault(c + 1, {})[size] = m
            row.append(f"{m['detection']:6.3f} ({m['isolation']:5.3f})")
        print(f"{size:5g}  " + "  ".join(row))
    # the shipped scenario's fault pattern (q2 faulty from t = 0)
    Zs, masks = zip(*[measure(truth, rng, faults=PAPER_FAULTS) for _ in range(args.seeds)])
    m = mixed_metrics(run_detector(block, np.stack(Zs), truth["tau"], params), np.stack(masks))
    report["paper_pattern"] = m
    print(f"\nfdi_model scenario's faults {PAPER_FAULTS}, {args.seeds} seeds: detection "
          f"{m['detection']:.3f}, isolation {m['isolation']:.3f}, false alarms {m['false_alarms']:.4f}; "
          + ", ".join(f"z[{c}] {v['detection']:.3f} ({v['isolation']:.3f})"
                      for c, v in m["per_channel"].items()))
    if args.closed_loop:
        rows = []
        for seed in range(1, args.closed_loop + 1):
            for faults in ((), PAPER_FAULTS):
                _, res, err, act = simulate_closed_loop(block, params, faults=faults, seed=seed)
                e = np.degrees(err[500:])
                m = mixed_metrics(res, act) if faults else {"false_alarms": float(res["alarm"].mean())}
                m.update(rms_deg=np.sqrt((e**2).mean(0)).tolist(), max_deg=np.abs(e).max(0).tolist(),
                         completed=len(err) == N_LAP * round(TS / H), faults=bool(faults), seed=seed)
                rows.append(m)
        report["closed_loop"] = rows
        print(f"\nclosed loop on zhat (fdi_closed_loop replica), {args.closed_loop} seeds; "
              "errors qd - q after 0.5 s (deg)")
        for m in rows:
            what = (f"faults: detection {m['detection']:.3f} isolation {m['isolation']:.3f} "
                    f"false alarms {m['false_alarms']:.4f}") if m["faults"] else \
                f"no fault: false alarms {m['false_alarms']:.4f}"
            print(f"seed {m['seed']} {what}; rms {np.round(m['rms_deg'], 3)} max "
                  f"{np.round(m['max_deg'], 3)}{'' if m['completed'] else ' (DIVERGED)'}")
    if args.cosim:
        per, far = cosim_check(args.cosim)
        report["cosim"] = {"ten_sigma": per, "far": far}
        print(f"\nthrough the FMUs (cosim, scenario fdi_model, bias 10 sigma in 2.09-3.14 s, "
              f"{args.cosim} seeds): fault-free false alarms {far:.2e}")
        for c, m in per.items():
            print(f"z[{c}]  detect {m['detection']:.4f}  isolate {m['isolation']:.4f}  "
                  f"delay max {m['delay_max_ms']:.0f} ms")
    print(f"\ntotal {time.time() - t0:.0f} s")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1, default=float))
    return report



def simulate_closed_loop(block, params=None, faults=(), seed=0, n_samples=N_LAP, d=(1.0, 1.0),
                         start_fraction=0.95, sigma=SIGMA_DEFAULT):
    """The fdi_closed_loop scenario in numpy: the adaptive controller fed the detector's zhat.

    Mirrors the co-simulation's semantics: at a sample instant the sensors sample the
    plant's outputs as delivered under the torque of the step before (the acceleration
    before the controller's step response to the new zhat), the detector gets that same
    torque (its torque input is where the master breaks the algebraic loop), and the
    controller's new torque acts from the instant on. Returns the sampled truth, the
    detector's outputs (``run`` layout, one run) and the joint errors ``qd - q`` (rad)
    at every 1 ms step.
    """
    plant = plant_block()
    p_plant = ca.DM(plant.default_vector("p"))
    xs, us = ca.SX.sym("x", 4), ca.SX.sym("u", 4)
    f = ca.Function("f", [xs, us], [plant.derivatives(0, xs, ca.DM(0, 1), us, p_plant)])
    k1 = f(xs, us)
    k2 = f(xs + H / 2 * k1, us)
    k3 = f(xs + H / 2 * k2, us)
    k4 = f(xs + H * k3, us)
    step = ca.Function("step", [xs, us], [xs + H / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    adaptive, theta = _adaptive_controller()
    per = round(TS / H)
    n_steps = n_samples * per
    tgrid = np.arange(n_steps) * H
    des = desired_functions().map(n_steps)(tgrid.reshape(1, -1))
    qd_all, dqd_all, ddqd_all = (np.array(des[i]) for i in range(3))
    qd_all[0] = np.unwrap(qd_all[0])
    x = np.concatenate([start_fraction * qd_all[:, 0], start_fraction * dqd_all[:, 0]])
    dist = np.asarray(d, float)
    p = np.array(block.default_vector("p"))
    for name, value in (params or {}).items():
        p[block.index("p", name)] = value
    nz = len(block.discrete_states)
    zs = np.array(block.initial(0, [], np.zeros(nz), np.zeros(len(block.inputs)), p)[1]).ravel()
    rng = np.random.default_rng(seed)
    names = [v.name for v in block.outputs]
    col = {nm: i for i, nm in enumerate(names)}
    ys, truth, errors, active, states = [], [], [], [], []
    # the torque acting before the first sample: the controller on the true state
    uc0 = np.concatenate([qd_all[:, 0], dqd_all[:, 0], ddqd_all[:, 0], x])
    tau = np.array(adaptive(theta, uc0)[0]).ravel()
    zhat = None
    for n in range(n_steps):
        if n % per == 0:
            k = n // per
            # sensors and detector see the plant under the torque applied so far
            clean = np.concatenate([x, np.array(f(x, np.concatenate([tau, dist]))).ravel()[2:4]])
            z = clean + rng.standard_normal(6) * np.asarray(sigma)
            act = np.zeros(6, bool)
            for c, size, k_on, k_off in faults:
                if k_on <= k < k_off:
                    z[c] += size
                    act[c] = True
            u = np.concatenate([z, tau])
            zs = np.array(block.update(k * TS, [], zs, u, p)).ravel()
            y = np.array(block.outputs_function(k * TS, [], zs, u, p)).ravel()
            zhat = y[col["zhat[1]"]:col["zhat[1]"] + 6]
            ys.append(y)
            states.append(zs)
            truth.append(clean)
            active.append(act)
        uc = np.concatenate([qd_all[:, n], dqd_all[:, n], ddqd_all[:, n], zhat[0:4]])
        tau, dtheta = (np.array(v).ravel() for v in adaptive(theta, uc))
        theta = theta + H * dtheta
        errors.append(qd_all[:, n] - x[0:2])
        x = np.array(step(x, np.concatenate([tau, dist]))).ravel()
        if not np.all(np.isfinite(x)) or np.abs(x).max() > 1e3:
            break
    ys = np.array(ys)[None]
    res = {"alarm": ys[:, :, col["alarm"]] > 0.5, "sensor": ys[:, :, col["sensor"]].round().astype(int),
           "DF": ys[:, :, col["DF[1]"]:col["DF[1]"] + 6], "zhat": ys[:, :, col["zhat[1]"]:col["zhat[1]"] + 6],
           "states": np.array(states)}
    return np.array(truth), res, np.array(errors), np.array(active)[None]


if __name__ == "__main__":
    main()
