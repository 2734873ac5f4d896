"""The arithmetic of benchmarks/fault_free_rate.py (its laps are a benchmark, not a test)."""
from __future__ import annotations

import argparse
import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binom

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def rate():
    sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location("fault_free_rate", BENCHMARKS / "fault_free_rate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("k, n", [(0, 100), (3, 2890), (22, 23120), (100, 100)])
def test_the_interval_is_the_exact_binomial_one(rate, k, n):
    """At each end the binomial tail beyond the observed count is 2.5 %."""
    low, high = rate.clopper_pearson(k, n)
    assert 0 <= low <= k / n <= high <= 1
    if k > 0:
        assert binom.sf(k - 1, n, low) == pytest.approx(0.025, rel=1e-6)
    else:
        assert low == 0
    if k < n:
        assert binom.cdf(k, n, high) == pytest.approx(0.025, rel=1e-6)
    else:
        assert high == 1


def test_the_verdict_says_where_the_interval_lies(rate):
    assert rate.verdict(0.0002, 0.0008) == "below the target"
    assert rate.verdict(0.0006, 0.0014).startswith("consistent")
    assert rate.verdict(0.0011, 0.002) == "ABOVE the target"


def test_the_chance_of_a_failed_set_counts_sets_above_the_target(rate):
    n = 578                                     # samples per lap after the start-up
    assert rate.chance_of_failed_set([0] * 40, n) == 0.0
    assert rate.chance_of_failed_set([9] * 40, n) == 1.0   # 45 of 2890 samples: 1.6 %
    # one seed of ten alarms on 3 samples (0.10 % of a 5-seed set): above 0.1 % only with it
    one = [3] + [0] * 9
    assert rate.chance_of_failed_set(one, n, draws=4000) == pytest.approx(0.5, abs=0.03)
    assert np.isnan(rate.chance_of_failed_set([0, 1], n))


@pytest.mark.parametrize("seeds, message", [("a-b", r"--seeds 'a-b': expected integers or ranges"),
                                            ("-3", r"expected integers or ranges"),
                                            ("", r"expected integers or ranges")])
def test_malformed_seeds_end_with_a_clear_error(rate, capsys, seeds, message):
    with pytest.raises(SystemExit) as stop:
        rate.harness.parse_seeds(argparse.ArgumentParser(prog="fault_free_rate.py"), seeds)
    assert stop.value.code == 2
    assert re.search(message, capsys.readouterr().err)


def test_an_unknown_algorithm_ends_with_a_clear_error(rate, capsys):
    with pytest.raises(SystemExit) as stop:
        rate.main(["--algorithms", "gauss-seidel,libcosim"])
    assert stop.value.code == 2
    assert "no algorithm 'libcosim'; the algorithms are gauss-seidel, jacobi" in capsys.readouterr().err


class _Calibrated(Exception):
    """Raised by the stand-in calibration: the test needs its arguments, not a calibration."""


@pytest.mark.parametrize("tool", ["fault_free_rate", "eval_fdi_model"])
@pytest.mark.parametrize("flags, base", [([], None), (["--recalibrate"], {"own_weight": 0.2})])
def test_recalibrate_calibrates_for_the_set_values(rate, monkeypatch, tmp_path, tool, flags, base):
    """Without --recalibrate the --set values override the default calibration; with it the
    scales are calibrated for them (an observer's parameter changes the residuals' spread)."""
    seen = []

    def calibration(cache, base=None):
        seen.append(base)
        raise _Calibrated

    monkeypatch.setattr(rate.harness, "calibration", calibration)
    main = rate.main if tool == "fault_free_rate" else rate.harness.main
    value = "own_weight=0.2" if tool == "fault_free_rate" else "fdi.own_weight=0.2"
    with pytest.raises(_Calibrated):
        main(["--set", value, "--cache", str(tmp_path), *flags])
    assert seen == [base]
