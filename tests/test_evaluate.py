"""Tests of workflows.evaluate on hand-made runs with known answers."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

from cosim.observers import Results
from workflows.evaluate import EvaluateError, evaluate, register

N = 628
BOUNDS = [round(k * N / 6) for k in range(7)]         # 0 105 209 314 419 523 628
EPISODES = [(2, BOUNDS[0], BOUNDS[1]), (4, BOUNDS[2], BOUNDS[3]), (6, BOUNDS[4], BOUNDS[5])]


def paper_pattern(rows_per_sample=1):
    """Truth of the fdi_paper pattern and a detector with known behaviour.

    * z[2] episode: alarms from sample 3 on, naming 2 except samples 10..19 (naming 1);
    * z[4] episode: alarms on every other sample from its start, always naming 4;
    * z[6] episode: never detected;
    * false alarms at samples 150, 151 (naming 3) and 600 (naming 5).
    """
    truth = np.zeros((N, 6))
    alarm = np.zeros(N)
    sensor = np.zeros(N)
    for c, a, b in EPISODES:
        truth[a:b, c - 1] = 1
    alarm[3:105], sensor[3:105] = 1, 2
    sensor[10:20] = 1
    alarm[209:314:2], sensor[209:314:2] = 1, 4
    alarm[[150, 151, 600]], sensor[[150, 151, 600]] = 1, [3, 3, 5]
    cols = [f"sensors.fault_active[{i}]" for i in range(1, 7)] + ["fdi.alarm", "fdi.sensor", "plant.q[1]"]
    data = np.column_stack([truth, alarm, sensor, np.sin(np.arange(N))])
    time = np.arange(N) * 0.01
    if rows_per_sample > 1:                                # finer communication grid, values held
        data = np.repeat(data, rows_per_sample, axis=0)
        time = np.arange(N * rows_per_sample) * (0.01 / rows_per_sample)
    types = ["Boolean"] * 6 + ["Boolean", "Integer", "Real"]
    return Results(time, data, cols, types)


def test_rates_and_confusion_of_the_paper_pattern():
    m = evaluate(paper_pattern())
    faulty = sum(b - a for _, a, b in EPISODES)
    detected = (105 - 3) + len(range(209, 314, 2))
    assert (m.n_samples, m.n_faulty, m.n_fault_free) == (N, faulty, N - faulty)
    assert m.detection_rate == pytest.approx(detected / faulty)
    assert m.false_alarm_rate == pytest.approx(3 / (N - faulty))
    assert m.isolation_accuracy == pytest.approx((detected - 10) / detected)
    assert m.detection_rate_by_channel == pytest.approx({2: 102 / 105, 4: 53 / 105, 6: 0.0})
    c = m.confusion
    assert c.shape == (7, 7) and c.sum() == N
    assert c[2, 2] == 92 and c[2, 1] == 10 and c[2, 0] == 3
    assert c[4, 4] == 53 and c[4, 0] == 52
    assert c[6, 0] == 104 and c[6, 1:].sum() == 0
    assert c[0, 3] == 2 and c[0, 5] == 1 and c[0, 0] == N - faulty - 3
    assert m.multi_fault_samples == 0


def test_episodes_and_delays():
    eps = evaluate(paper_pattern()).episodes
    assert [(e.channel, e.samples) for e in eps] == [(2, 105), (4, 105), (6, 104)]
    assert eps[0].t_on == 0.0 and eps[0].t_off == pytest.approx(1.05)
    assert eps[0].delay == pytest.approx(0.03) and eps[0].isolation_delay == pytest.approx(0.03)
    assert eps[1].delay == pytest.approx(0.0) and eps[1].detected
    assert eps[2].delay is None and eps[2].isolation_delay is None and not eps[2].detected


def test_fine_grid_counts_each_sample_once():
    a, b = evaluate(paper_pattern()), evaluate(paper_pattern(rows_per_sample=10))
    assert a.to_dict() == b.to_dict()


def test_csv_and_results_object_agree(tmp_path):
    res = paper_pattern(rows_per_sample=10)
    path = res.to_csv(tmp_path / "run.csv")
    assert evaluate(path).to_dict() == evaluate(res).to_dict()
    assert evaluate(str(path)).n_samples == N


def test_isolation_delay_differs_from_detection_delay():
    res = paper_pattern()
    data = np.column_stack([res[c] for c in res.columns]).astype(float)
    data[3:8, 7] = 5                                       # first alarms name the wrong channel
    m = evaluate(Results(res.time, data, res.columns, res.types))
    assert m.episodes[0].delay == pytest.approx(0.03)
    assert m.episodes[0].isolation_delay == pytest.approx(0.08)


def test_simultaneous_faults_are_left_out_of_the_confusion_matrix():
    res = paper_pattern()
    data = np.column_stack([res[c] for c in res.columns]).astype(float)
    data[50:60, 0] = 1                                     # z[1] faulty too, samples 50..59
    m = evaluate(Results(res.time, data, res.columns, res.types))
    assert m.multi_fault_samples == 10
    assert m.confusion.sum() == N - 10
    assert m.isolation_accuracy == pytest.approx(
        evaluate(res).isolation_accuracy)                  # naming either faulty channel is right


def test_table_mentions_every_metric():
    text = evaluate(paper_pattern()).table()
    for word in ("detection rate", "false-alarm rate", "isolation accuracy", "confusion",
                 "z[6]", "missed", "detected after 30 ms"):
        assert word in text


def test_missing_detector_column_is_named(tmp_path):
    path = paper_pattern().to_csv(tmp_path / "run.csv")
    with pytest.raises(EvaluateError, match=r"run\.csv: no column 'model\.alarm'.*--detector"):
        evaluate(path, detector="model")


def test_missing_file_and_bad_csv(tmp_path):
    with pytest.raises(EvaluateError, match=r"nope\.csv: results file not found"):
        evaluate(tmp_path / "nope.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,fdi.alarm\n0,1\n")
    with pytest.raises(EvaluateError, match=r"bad\.csv: not a results CSV \(the first column must be 'time'\)"):
        evaluate(bad)


def test_sensor_out_of_range_is_refused():
    res = paper_pattern()
    data = np.column_stack([res[c] for c in res.columns]).astype(float)
    data[20, 7] = 9
    with pytest.raises(EvaluateError, match=r"fdi\.sensor = 9 at t = 0\.2 s is not a channel 0\.\.6"):
        evaluate(Results(res.time, data, res.columns, res.types))


def test_cli_prints_the_table(tmp_path, capsys):
    path = paper_pattern().to_csv(tmp_path / "run.csv")
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["evaluate", str(path), "--detector", "fdi"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "detector fdi: 628 samples" in out and "isolation accuracy" in out


def test_cli_error_is_one_line(tmp_path, capsys):
    from cosim.cli import main
    assert main(["evaluate", str(tmp_path / "missing.csv")]) == 1
    errors = [l for l in capsys.readouterr().err.splitlines() if "warning" not in l]
    assert len(errors) == 1                                  # one line, no traceback
    assert errors[0].startswith("armcosim: error: ") and errors[0].endswith("missing.csv: results file not found")
