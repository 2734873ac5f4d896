"""Child process of tests/test_sanitizers.py: runs under a sanitizer runtime (LD_PRELOAD).

    python tests/sanitizer_driver.py CONFIG.json

CONFIG names the sanitizer (``address`` or ``thread``), the sanitized FMUs
(block name -> path), sanitized tiny FMUs, the sanitized native core and a
build root holding the sanitized FMUs under ``fmus/``. Prints one
``CLEAN <what ran>`` line at the end; any sanitizer report ends the process
with the sanitizer's exit code before that.

address: the contract cases (tests/test_fmu_contract.py) and the fuzz cases
(tests/test_fmi_fuzz.py) on every FMU, then master runs through the native
core (every shipped scenario, Jacobi, loops iterated, overrides, Integer and
Boolean connections, runs that fail part-way), each checked bit-identical
against the Python loop.

thread: two simulations at a time in threads, through the native core, with
runs that fail (so FMUs log) mixed in, and the core's logger called from
both threads.
"""
from __future__ import annotations

import ctypes
import json
import os
import sys
import threading
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def use_core(path):
    import cosim.native.build as native
    native._core = native.load_core(Path(path))


def contract_and_fuzz(fmus: dict, sequences: int) -> int:
    import test_fmi_fuzz as fz
    import test_fmu_contract as ct
    names = list(fmus)
    done = 0
    for i, name in enumerate(names):
        path = Path(fmus[name])
        block_fmu = (name, path)
        ct.test_simulates_in_fmpy_cosimulation(block_fmu)
        ct.test_simulates_in_fmpy_model_exchange_or_refuses_it_clearly(block_fmu)
        ct.test_refuses_wrong_call_order(block_fmu)
        ct.test_refuses_non_finite_inputs_and_setting_outputs(block_fmu)
        ct.test_guid_mismatch_is_refused(block_fmu)
        other = Path(fmus[names[(i + 1) % len(names)]])
        build = {name: path, names[(i + 1) % len(names)]: other}.__getitem__
        statuses, calls = fz.fuzz(fz.Raw(path), seed=7000 + i, sequences=sequences, other=fz.Raw(other))
        assert statuses <= {0, 1, 2, 3}, statuses
        for h in (1e22, 1e15, 1e300, float("inf"), float("nan"), -1e-3, 0.0):
            fz.test_huge_and_non_finite_steps_are_refused_at_once(name, h, build, None)
        fz.test_a_step_below_the_time_resolution_is_refused(name, build)
        fz.test_the_stop_time_of_setup_experiment_is_enforced(name, build)
        fz.test_states_of_another_fmu_are_refused(name, build)
        fz.test_forged_states_are_refused(name, build)
        done += calls
    return done


def _same(a, b):
    import numpy as np
    assert a.columns == b.columns and len(a) == len(b)
    np.testing.assert_array_equal(a.data, b.data)


def _both(system, **kw):
    """Native and Python loops, finished or failed alike: the same rows, the same message."""
    from cosim.errors import ModelError
    out = []
    for native in (True, False):
        try:
            out.append((system.simulate(native=native, progress=False, **kw), None))
        except ModelError as exc:
            out.append((exc.partial, str(exc)))
    (a, ea), (b, eb) = out
    assert ea == eb, (ea, eb)
    _same(a, b)


def master_runs(tiny: dict, tmp: Path) -> int:
    """Every shape of schedule through the sanitized core, against the Python loop."""
    import cosim
    from cosim.errors import ModelError
    from tiny_systems import system_file
    runs = 0
    for scenario in ("pd", "ct_exact", "adaptive", "nn", "fdi_paper", "fdi_model", "fdi_closed_loop"):
        s = cosim.load(scenario)
        for algorithm in ("gauss-seidel", "jacobi"):
            _both(s, stop_time=0.5, algorithm=algorithm, timing=True)
            runs += 2
    s = cosim.load("fdi_paper")
    s.override(0.2, "sensors.fault[2].size", 0.3).override(0.25, "controller.q[1]", 0.1)
    _both(s, stop_time=0.5, record_every=7)
    loop = system_file(tmp / "loop.ssd", tiny, {"a": "gain", "b": "sum2", "r": "ramp"},
                       ["r.y -> b.u2", "b.y -> a.u", "a.y -> b.u1"], stop=0.2, bindings={"a": {"k": 0.5}})
    _both(cosim.load(loop), loops="iterate")
    fail = system_file(tmp / "fail.ssd", tiny, {"s": "sqrtblk"}, [], stop=1.0, bindings={"s": {"T": 0.5}})
    for native in (True, False):
        try:
            cosim.load(fail).simulate(native=native, out=tmp / f"partial{native}.csv")
        except ModelError as exc:
            assert len(exc.partial) == 51
        runs += 1
    return runs + 3


def threads(tiny: dict, tmp: Path, rounds: int) -> int:
    """Two simulations at a time, failing ones mixed in; the core's logger from both threads."""
    import cosim
    from cosim.errors import ModelError
    from cosim.slave import RunLog
    from tiny_systems import system_file
    good = system_file(tmp / "good.ssd", tiny, {"r": "ramp", "g": "gain", "i": "integrator"},
                       ["r.y -> g.u", "g.y -> i.u"], stop=2.0, step=0.001)
    bad = system_file(tmp / "bad.ssd", tiny, {"s": "sqrtblk"}, [], stop=1.0, step=0.001, bindings={"s": {"T": 0.3}})
    errors = []
    count = [0]

    def work(k):
        try:
            for r in range(rounds):
                res = cosim.load(good).simulate(progress=False)
                assert res["i.y"][-1] > 0
                try:
                    cosim.load(bad).simulate(progress=False)
                except ModelError as exc:
                    assert "became NaN" in str(exc), exc
                if k == 0 and r == 0:
                    s = cosim.load("pd")
                    s.simulate(stop_time=0.5, progress=False)
                count[0] += 2
        except BaseException as exc:  # noqa: BLE001 - reported by the main thread
            errors.append(exc)

    def log_storm(k):
        log = RunLog()
        f = log._core.cosim_logger
        f.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p]
        for i in range(3000):
            f(log.env, f"t{k}".encode(), 3, b"logStatusError", b"message %d of this thread")
        assert all(m.startswith(f"[t{k}]") for m in log.messages())
        log.close()

    ts = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    ts += [threading.Thread(target=log_storm, args=(k,)) for k in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    if errors:
        raise errors[0]
    return count[0]


def main():
    cfg = json.loads(Path(sys.argv[1]).read_text())
    os.environ["ARMCOSIM_BUILD"] = cfg["build"]
    os.environ["ARMCOSIM_NO_ENSURE"] = "1"      # run the sanitized FMUs as they are
    use_core(cfg["core"])
    tmp = Path(cfg["tmp"])
    if cfg["sanitizer"] == "address":
        calls = contract_and_fuzz(cfg["fmus"], cfg["sequences"])
        runs = master_runs(cfg["tiny"], tmp)
        print(f"CLEAN {len(cfg['fmus'])} FMUs, {calls} fuzzed fmi2 calls, {runs} master runs", flush=True)
    else:
        runs = threads(cfg["tiny"], tmp, cfg["rounds"])
        print(f"CLEAN {runs} simulations in two threads", flush=True)


if __name__ == "__main__":
    main()
