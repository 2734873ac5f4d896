"""Tests of workflows.evaluate on hand-made runs with known answers."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

from cosim.observers import Results
from workflows.evaluate import (EvaluateError, Rules, Series, compute, evaluate, held_rows, lap_rows,
                                register, series_of, sustained_start)

N = 628
BOUNDS = [round(k * N / 6) for k in range(7)]         # 0 105 209 314 419 523 628
EPISODES = [(2, BOUNDS[0], BOUNDS[1]), (4, BOUNDS[2], BOUNDS[3]), (6, BOUNDS[4], BOUNDS[5])]
TRUTH = [f"sensors.fault_active[{i}]" for i in range(1, 7)]


def record(columns: dict, rows_per_sample=1, types=None):
    """A results object as the master writes it: one row per sample, values held on a finer
    grid if asked, and the end point t = N * 10 ms as the last row."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], float) for n in names])
    n = len(data)
    data = np.repeat(data, rows_per_sample, axis=0)
    data = np.vstack([data, data[-1:]])                   # the end point holds the last values
    time = np.arange(n * rows_per_sample + 1) * (0.01 / rows_per_sample)
    return Results(time, data, names, types)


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
    cols = dict(zip(TRUTH, truth.T)) | {"fdi.alarm": alarm, "fdi.sensor": sensor, "plant.q[1]": np.sin(np.arange(N))}
    return record(cols, rows_per_sample, ["Boolean"] * 6 + ["Boolean", "Integer", "Real"])


def modified(res, **changes):
    """A copy of ``res`` with columns replaced: ``changes[name] = f(column) -> column``."""
    cols = {c: np.array(res[c], float) for c in res.columns}
    for name, f in changes.items():
        cols[name.replace("__", ".")] = f(cols.get(name.replace("__", "."), np.zeros(len(res.time))).copy())
    return Results(res.time, np.column_stack(list(cols.values())), list(cols))


def same(a, b) -> bool:
    """Equal metrics (NaN equal to NaN)."""
    import json
    return json.dumps(a.to_dict(), sort_keys=True) == json.dumps(b.to_dict(), sort_keys=True)


def series(n, truth, alarm, sensor=None, faulty=None, z=None, ref=None):
    t = np.arange(n) * 0.01
    return Series(t=t, truth=np.asarray(truth, bool), alarm=np.asarray(alarm, bool),
                  sensor=np.zeros(n, int) if sensor is None else np.asarray(sensor, int),
                  faulty=None if faulty is None else np.asarray(faulty, bool), z=z, reference=ref)


# ---------------------------------------------------------------- samples
def test_a_lap_is_628_samples_and_the_end_point_is_not_one():
    time = np.arange(6281) * 0.001                          # 0 .. 6.28 s at 1 ms, as `armcosim run` writes
    rows = lap_rows(time)
    assert rows.size == 628 and time[rows[-1]] == pytest.approx(6.27)
    assert evaluate(paper_pattern()).n_samples == N
    # a record ending between sample instants keeps its last instant
    assert lap_rows(np.arange(6286) * 0.001).size == 629


def test_fine_grid_counts_each_sample_once():
    a, b = evaluate(paper_pattern()), evaluate(paper_pattern(rows_per_sample=10))
    assert same(a, b)


# ---------------------------------------------------------------- the verdict held over a sample
def test_held_rows_are_the_last_row_before_the_next_instant():
    fine = np.arange(6281) * 0.001                          # 1 ms record of a 10 ms detector
    rows = lap_rows(fine)
    held = held_rows(fine, rows)
    np.testing.assert_array_equal(held, rows + 9)           # t_k + 9 ms
    coarse = np.arange(629) * 0.01                          # a record at the sample rate
    np.testing.assert_array_equal(held_rows(coarse, lap_rows(coarse)), lap_rows(coarse))
    # a record with an extra row at an instant (a repeated time) and nothing in between keeps t_k
    repeated = np.array([0.0, 0.0, 0.01, 0.02, 0.03])
    rows = lap_rows(repeated)
    np.testing.assert_array_equal(rows, [0, 2, 3])
    np.testing.assert_array_equal(held_rows(repeated, rows), rows)
    # the last sample of a record ending between instants holds until the record ends
    np.testing.assert_array_equal(held_rows(np.arange(26) * 0.001, [0, 10, 20]), [9, 19, 25])
    # a record at the sample rate ending inside the last interval: that row holds its verdict
    np.testing.assert_array_equal(held_rows(np.array([0.0, 0.01, 0.02, 0.025]), [0, 1, 2]), [0, 1, 3])


def jacobi_like(res):
    """A 1 ms record in which the detector's outputs at each sample instant t_k still hold the
    verdict of the previous sample (an update evaluated before a Jacobi master set the inputs
    of t_k), and from t_k + 1 ms the verdict of sample k: the value held over the interval."""
    out = {c: np.array(res[c], float) for c in res.columns}
    for name in ("fdi.alarm", "fdi.sensor"):
        v = out[name].copy()
        at = np.arange(10, len(v) - 1, 10)                # t_k rows of samples k >= 1
        v[at] = out[name][at - 10]
        out[name] = v
    return Results(res.time, np.column_stack(list(out.values())), list(out))


def test_a_verdict_is_read_from_the_value_held_over_its_interval():
    gauss_seidel = paper_pattern(rows_per_sample=10)
    stale = jacobi_like(gauss_seidel)
    rows = lap_rows(stale.time)
    at_tk = lambda r: np.asarray(r["fdi.alarm"])[rows]  # noqa: E731
    assert (at_tk(stale) != at_tk(gauss_seidel)).sum() > 50    # the t_k rows differ ...
    assert same(evaluate(stale), evaluate(gauss_seidel))       # ... the held verdict does not


def test_held_values_leave_gauss_seidel_figures_unchanged():
    """Values held between instants: the series read with the held rule equals the one read at
    the sample instants, sample for sample (so every Gauss-Seidel figure is as before)."""
    res = paper_pattern(rows_per_sample=10)
    series, _ = series_of(res)
    rows = lap_rows(res.time)
    np.testing.assert_array_equal(series.alarm, np.asarray(res["fdi.alarm"])[rows] > 0.5)
    np.testing.assert_array_equal(series.sensor, np.rint(np.asarray(res["fdi.sensor"])[rows]))


# ---------------------------------------------------------------- rates and windows
def test_rates_and_confusion_of_the_paper_pattern():
    m = evaluate(paper_pattern())
    faulty = sum(b - a for _, a, b in EPISODES)
    detected = (105 - 3) + len(range(209, 314, 2))
    assert (m.n_samples, m.n_faulty, m.n_fault_free) == (N, faulty, N - faulty)
    assert m.detection_rate == pytest.approx(detected / faulty)
    assert m.isolation_accuracy == pytest.approx((detected - 10) / detected)
    assert m.detection_rate_by_channel == pytest.approx({2: 102 / 105, 4: 53 / 105, 6: 0.0})
    assert m.channels[2].isolation_accuracy == pytest.approx(92 / 102)
    assert m.channels[4].isolation_accuracy == 1.0 and np.isnan(m.channels[6].isolation_accuracy)
    assert m.healthy_named == pytest.approx(10 / detected)
    c = m.confusion
    assert c.shape == (7, 7) and c.sum() == N
    assert c[2, 2] == 92 and c[2, 1] == 10 and c[2, 0] == 3
    assert c[4, 4] == 53 and c[4, 0] == 52
    assert c[6, 0] == 104 and c[6, 1:].sum() == 0
    assert c[0, 3] == 2 and c[0, 5] == 1 and c[0, 0] == N - faulty - 3
    assert m.multi_fault_samples == 0 and m.named_by == "sensor"


def test_false_alarms_per_window():
    # start-up 0..49 is all faulty (z2 from t = 0); post-fault windows are the 50 samples after
    # each fault: [105, 155), [314, 364), [523, 573); the rest of the fault-free samples is nominal
    m = evaluate(paper_pattern())
    assert m.window_samples == {"startup": 0, "nominal": 314 - 150, "post": 150}
    assert np.isnan(m.false_alarm_rate_startup)
    assert m.false_alarm_rate_post == pytest.approx(2 / 150)         # samples 150, 151
    assert m.false_alarm_rate_nominal == pytest.approx(1 / 164)      # sample 600
    assert m.false_alarm_rate == pytest.approx(3 / 314)              # after start-up, both together


def test_start_up_false_alarms_are_reported_apart():
    res = paper_pattern()
    cols = {c: np.array(res[c], float)[:-1] for c in res.columns}
    for c in TRUTH:
        cols[c][:] = 0                                         # no fault at all
    cols["fdi.alarm"][:] = 0
    cols["fdi.alarm"][[0, 1, 2, 3, 60]] = 1                    # 4 in start-up, 1 after
    m = evaluate(record(cols))
    assert m.window_samples == {"startup": 50, "nominal": N - 50, "post": 0}
    assert m.false_alarm_rate_startup == pytest.approx(4 / 50)
    assert m.false_alarm_rate == m.false_alarm_rate_nominal == pytest.approx(1 / (N - 50))
    m0 = evaluate(record(cols), rules=Rules(startup=0.0))
    assert m0.false_alarm_rate == pytest.approx(5 / N) and m0.window_samples["startup"] == 0


def test_post_window_stops_at_the_next_fault():
    n = 200
    truth = np.zeros((n, 6))
    truth[60:80, 0] = 1
    truth[100:150, 1] = 1                                      # next onset 20 samples after t_off
    m = compute(series(n, truth, np.zeros(n)))
    assert m.window_samples["post"] == 20 + 50
    assert [e.post_samples for e in m.episodes] == [20, 50]


# ---------------------------------------------------------------- sustained alarms
def test_sustained_start():
    assert sustained_start([0, 1, 0, 1, 1, 1, 0], 3) == 3
    assert sustained_start([1, 0, 1, 0, 1, 0], 3) is None
    assert sustained_start([1, 1], 3) == 0                     # shorter than m: all of it
    assert sustained_start([1, 0, 1, 1, 0], 1) == 0
    assert sustained_start([], 3) is None


def test_episode_delays_use_the_first_sustained_alarm():
    eps = evaluate(paper_pattern()).episodes
    assert [(e.channel, e.samples) for e in eps] == [(2, 105), (4, 105), (6, 104)]
    assert eps[0].t_on == 0.0 and eps[0].t_off == pytest.approx(1.05)
    assert eps[0].delay == pytest.approx(0.03) and eps[0].isolation_delay == pytest.approx(0.03)
    # z[4] alarms on every other sample: never 3 in a row, so never a sustained detection
    assert eps[1].delay is None and not eps[1].detected
    assert eps[2].delay is None and eps[2].isolation_delay is None
    one = evaluate(paper_pattern(), rules=Rules(sustain=1)).episodes
    assert one[1].delay == pytest.approx(0.0) and one[1].detected


def test_a_false_alarm_at_onset_is_not_a_zero_delay():
    n = 100
    truth = np.zeros((n, 6))
    truth[40:, 2] = 1
    alarm = np.zeros(n)
    alarm[40] = 1                                              # coincides with the onset
    alarm[55:] = 1                                             # the real detection
    m = compute(series(n, truth, alarm, sensor=np.where(alarm > 0, 3, 0)))
    assert m.episodes[0].delay == pytest.approx(0.15)
    assert m.episodes[0].isolation_delay == pytest.approx(0.15)


def test_isolation_delay_differs_from_detection_delay():
    res = modified(paper_pattern(), fdi__sensor=lambda s: np.where((np.arange(len(s)) >= 3)
                                                                   & (np.arange(len(s)) < 8), 5, s))
    m = evaluate(res)
    assert m.episodes[0].delay == pytest.approx(0.03)
    # names 5 on 3..7, 2 on 8..9 (two samples: not sustained), 1 on 10..19, 2 from 20 on
    assert m.episodes[0].isolation_delay == pytest.approx(0.20)
    assert evaluate(res, rules=Rules(sustain=2)).episodes[0].isolation_delay == pytest.approx(0.08)


def test_time_for_the_alarm_to_end_after_t_off():
    eps = evaluate(paper_pattern()).episodes
    # z[2]: false alarms at 150, 151 inside its post-fault window [105, 155): over at t[152] - t[105]
    assert eps[0].alarm_end == pytest.approx(0.47) and eps[0].post_samples == 50
    assert eps[1].alarm_end == 0.0 and eps[2].alarm_end == 0.0


def test_a_latching_alarm_never_ends():
    n = 300
    truth = np.zeros((n, 6))
    truth[100:150, 3] = 1
    alarm = np.zeros(n)
    alarm[105:] = 1                                            # latches after the fault
    m = compute(series(n, truth, alarm, sensor=np.where(alarm > 0, 1, 0)))
    (e,) = m.episodes
    assert e.alarm_end is None and m.worst_alarm_end == np.inf
    # nominal: 50..99 quiet, 200..299 alarmed
    assert m.false_alarm_rate_post == 1.0 and m.false_alarm_rate_nominal == pytest.approx(100 / 150)
    assert "alarm not over 500 ms after t_off" in m.table()
    alarm[150:162] = 1
    alarm[162:] = 0                                            # ends 120 ms after t_off
    m = compute(series(n, truth, alarm, sensor=np.where(alarm > 0, 4, 0)))
    assert m.episodes[0].alarm_end == pytest.approx(0.12) and m.worst_alarm_end == pytest.approx(0.12)
    assert m.false_alarm_rate_post == pytest.approx(12 / 50) and m.false_alarm_rate_nominal == 0.0


# ---------------------------------------------------------------- several faults, faulty[k]
def two_faults(n=200):
    """z[2] and z[4] faulty on samples 50..149; the detector's faulty[k] outputs:
    both named on 50..99, z[2] with the healthy z[6] on 100..119, z[4] alone on 120..149."""
    truth = np.zeros((n, 6), bool)
    truth[50:150, [1, 3]] = True
    alarm = np.zeros(n, bool)
    alarm[50:150] = True
    faulty = np.zeros((n, 6), bool)
    faulty[50:100, [1, 3]] = True
    faulty[100:120, [1, 5]] = True
    faulty[120:150, 3] = True
    faulty[170, 0] = True                                      # flagged without an alarm: ignored
    sensor = np.where(alarm, 4, 0)
    return truth, alarm, sensor, faulty


def test_two_faults_with_set_valued_isolation():
    truth, alarm, sensor, faulty = two_faults()
    m = compute(series(200, truth, alarm, sensor, faulty))
    assert m.named_by == "faulty[k]" and m.multi_fault_samples == 100
    assert m.isolation_accuracy == pytest.approx(50 / 100)       # named set == {2, 4}
    assert m.healthy_named == pytest.approx(20 / 100)
    # from 100 ms after the onset (samples 60..149): both named on 60..99, z[6] named on 100..119
    assert m.all_named_multi == pytest.approx(40 / 90)
    assert m.healthy_named_multi == pytest.approx(20 / 90)
    m0 = compute(series(200, truth, alarm, sensor, faulty), rules=Rules(settle=0.0))
    assert m0.all_named_multi == pytest.approx(50 / 100) and m0.healthy_named_multi == pytest.approx(20 / 100)
    assert m.channels[2].isolation_accuracy == pytest.approx(70 / 100)
    assert m.channels[4].isolation_accuracy == pytest.approx(80 / 100)
    assert m.false_alarm_rate == 0.0
    assert m.confusion.sum() == 200 - 100                        # multi-fault samples left out


def test_two_faults_with_a_single_sensor_output_are_never_isolated_right():
    truth, alarm, sensor, _ = two_faults()
    m = compute(series(200, truth, alarm, sensor))
    assert m.named_by == "sensor"
    assert m.isolation_accuracy == 0.0 and m.all_named_multi == 0.0 and m.healthy_named == 0.0
    assert m.channels[4].isolation_accuracy == 1.0 and m.channels[2].isolation_accuracy == 0.0


def test_faulty_outputs_are_read_from_a_record():
    truth, alarm, sensor, faulty = two_faults(N)
    cols = (dict(zip(TRUTH, truth.T)) | {"fdi.alarm": alarm, "fdi.sensor": sensor}
            | {f"fdi.faulty[{i}]": faulty[:, i - 1] for i in range(1, 7)})
    m = evaluate(record(cols))
    assert m.named_by == "faulty[k]" and m.all_named_multi == pytest.approx(40 / 90)
    del cols["fdi.faulty[6]"]                                  # an incomplete set: fall back to sensor
    assert evaluate(record(cols)).named_by == "sensor"


# ---------------------------------------------------------------- visible samples
def with_signals(truth, z, ref, alarm, sensor, ref_component="plant"):
    cols = dict(zip(TRUTH, np.asarray(truth, float).T)) | {"fdi.alarm": alarm, "fdi.sensor": sensor}
    cols |= {f"sensors.z[{i}]": z[:, i - 1] for i in range(1, 7)}
    cols |= {f"{ref_component}.{s}": ref[:, i] for i, s in
             enumerate(("q[1]", "q[2]", "dq[1]", "dq[2]", "ddq[1]", "ddq[2]"))}
    return record(cols)


SIGMA = np.array([1e-3, 1e-3, 5e-3, 5e-3, 5e-2, 5e-2])


def smooth_signals(n=N):
    t = np.arange(n) * 0.01
    return np.column_stack([np.sin(t + i) * (i + 1) for i in range(6)])


def test_a_step_effect_is_visible_from_two_samples_before_the_step():
    # stuck-like: effect 0 on 100..199, 10 sigma on 200..399; the 9-sample moving mean exceeds
    # 3 sigma once 3 of its samples carry the step, i.e. from sample 198 on
    ref = smooth_signals()
    truth = np.zeros((N, 6))
    truth[100:400, 1] = 1
    z = ref.copy()
    z[200:400, 1] += 10 * SIGMA[1]
    alarm = np.zeros(N)
    alarm[250:400] = 1
    m = evaluate(with_signals(truth, z, ref, alarm, np.where(alarm > 0, 2, 0)), sigma=SIGMA)
    assert m.reference == "plant" and m.reference_lag == [0] * 6 and m.sigma_source == "given"
    assert m.channels[2].visible == 400 - 198 == m.n_visible == m.episodes[0].visible
    assert m.channels[2].detection_rate_visible == pytest.approx(150 / 202)
    assert m.detection_rate_visible == pytest.approx(150 / 202)
    assert m.channels[2].detection_rate == pytest.approx(150 / 300)
    assert m.channels[2].isolation_accuracy_visible == 1.0 and m.isolation_accuracy_visible == 1.0


@pytest.mark.parametrize("size, visible_share", [(10.0, 1.0), (1.0, 0.0)])
def test_noisy_bias_is_visible_when_it_exceeds_k_noise_std(size, visible_share):
    ref = smooth_signals()
    z = ref + np.random.default_rng(3).normal(size=ref.shape) * SIGMA
    truth = np.zeros((N, 6))
    truth[300:500, 4] = 1
    z[300:500, 4] += size * SIGMA[4]
    m = evaluate(with_signals(truth, z, ref, np.zeros(N), np.zeros(N)))
    np.testing.assert_allclose(m.sigma, SIGMA, rtol=0.15)        # estimated from fault-free samples
    assert m.sigma_source.startswith("estimated")
    assert m.channels[5].visible == round(visible_share * 200)


def test_gain_is_visible_only_where_the_signal_is_large():
    ref = smooth_signals()
    truth = np.zeros((N, 6))
    truth[:, 3] = 1
    truth[:60, 3] = 0                                           # fault-free samples to fit the lag on
    z = ref.copy()
    gain = 0.01
    z[60:, 3] *= 1 + gain
    m = evaluate(with_signals(truth, z, ref, np.zeros(N), np.zeros(N)), sigma=SIGMA)
    expected = np.abs(gain * ref[60:, 3]) > 3 * SIGMA[3]
    assert 0 < expected.sum() < len(expected)
    assert abs(m.channels[4].visible - expected.sum()) <= 4         # the moving mean blurs the edges


def test_a_lagging_reference_is_aligned():
    # a Jacobi master: the sample at t_k holds the signal of t_{k-1}
    ref = smooth_signals()
    z = np.vstack([ref[:1], ref[:-1]]) + np.random.default_rng(5).normal(size=ref.shape) * SIGMA
    truth = np.zeros((N, 6))
    truth[400:, 0] = 1
    z[400:, 0] += 5 * SIGMA[0]
    m = evaluate(with_signals(truth, z, ref, np.zeros(N), np.zeros(N), ref_component="sensors"))
    assert m.reference == "sensors" and m.reference_lag == [1] * 6
    np.testing.assert_allclose(m.sigma, SIGMA, rtol=0.15)
    assert m.channels[1].visible == N - 400


def test_channels_share_one_lag_where_one_of_them_cannot_tell():
    # ddq[2]'s signal barely moves between samples: alone, its noise picks the lag (either way);
    # the channels are sampled together, so it takes the lag the others show clearly
    ref = smooth_signals()
    ref[:, 5] = 1e-4 * np.arange(N)
    z = np.vstack([ref[:1], ref[:-1]]) + np.random.default_rng(11).normal(size=ref.shape) * SIGMA
    truth = np.zeros((N, 6))
    truth[400:, 5] = 1
    m = evaluate(with_signals(truth, z, ref, np.zeros(N), np.zeros(N)))
    assert m.reference_lag == [1] * 6


def test_given_lags_are_used_and_checked():
    ref = smooth_signals()
    z = np.vstack([ref[:1], ref[:-1]])
    truth = np.zeros((N, 6))
    truth[400:, 0] = 1
    record_ = with_signals(truth, z, ref, np.zeros(N), np.zeros(N))
    assert evaluate(record_).reference_lag == [1] * 6
    assert evaluate(record_, lags=[0, 1, 2, 0, 1, 2]).reference_lag == [0, 1, 2, 0, 1, 2]
    assert evaluate(record_, lags=[0] * 6, sigma=SIGMA).channels[1].visible > 0   # misaligned motion looks faulty
    for bad in ([1] * 5, [3] * 6, [0.5] * 6):
        with pytest.raises(EvaluateError, match=r"evaluate: lags needs 6 whole numbers of samples in 0\.\.2"):
            evaluate(record_, lags=bad)


def test_without_a_reference_visibility_is_not_available():
    m = evaluate(paper_pattern())
    assert m.reference == "" and np.isnan(m.detection_rate_visible) and m.n_visible == 0
    assert "visible samples: n/a (record the sensors' inputs or the plant's q, dq, ddq)" in m.table()


# ---------------------------------------------------------------- files and errors
def test_csv_parquet_and_results_object_agree(tmp_path):
    res = paper_pattern(rows_per_sample=10)
    csv, parquet = res.to_csv(tmp_path / "run.csv"), res.to_parquet(tmp_path / "run.parquet")
    assert same(evaluate(csv), evaluate(res)) and same(evaluate(parquet), evaluate(res))
    assert evaluate(str(parquet)).n_samples == N


def test_table_mentions_every_metric():
    text = evaluate(paper_pattern()).table()
    for word in ("detection rate", "false alarms after start-up", "start-up (t < 0.5 s)", "nominal",
                 "post-fault (0.5 s)", "isolation accuracy", "healthy channel named", "confusion", "z[6]",
                 "missed", "detected after 30 ms", "first of 3 consecutive alarmed samples",
                 "alarm over 470 ms after t_off"):
        assert word in text, word


def test_missing_detector_column_names_the_detector_option(tmp_path):
    path = paper_pattern().to_csv(tmp_path / "run.csv")
    with pytest.raises(EvaluateError, match=r"run\.csv: no column 'model\.alarm' \(the detector's verdict: "
                                            r"record it, or name the detector's component with --detector\)"):
        evaluate(path, detector="model")


def test_missing_truth_column_names_the_truth_option(tmp_path):
    res = Results(np.arange(3) * 0.01, np.zeros((3, 2)), ["plant.q[1]", "controller.tau[1]"])
    path = res.to_csv(tmp_path / "pd.csv")
    with pytest.raises(EvaluateError) as info:
        evaluate(path)
    text = str(info.value)
    assert text.startswith(f"{tmp_path / 'pd.csv'}: no column")
    assert "no column 'sensors.fault_active[1]' (the fault truth: record the sensors block's outputs, " \
           "or name its component with --truth)" in text
    assert "components in the file: controller, plant" in text
    res = paper_pattern()
    with pytest.raises(EvaluateError, match=r"no column 'meas\.fault_active\[1\]'.*--truth"):
        evaluate(res, truth="meas")


@pytest.mark.parametrize("content, message", [
    (None, r"nope\.csv: results file not found"),
    (b"", r"x: empty file, not a results file"),
    (b"t,fdi.alarm\n0,1\n", r"x: first column is \['t'\], expected 'time'"),
    (bytes(range(256)) * 4, r"x: binary data, neither a results CSV nor Parquet"),
    (b"PAR1 not really parquet", r"x: unreadable results file"),
])
def test_bad_files(tmp_path, content, message):
    path = tmp_path / ("nope.csv" if content is None else "x")
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(EvaluateError, match=message):
        evaluate(path)


def test_a_directory_is_refused(tmp_path):
    with pytest.raises(EvaluateError, match=r"is a directory, not a results file; give the \.csv or "
                                            r"\.parquet file written by armcosim run --out"):
        evaluate(tmp_path)


def test_sensor_out_of_range_is_refused():
    res = modified(paper_pattern(), fdi__sensor=lambda s: np.where(np.arange(len(s)) == 20, 9, s))
    with pytest.raises(EvaluateError, match=r"fdi\.sensor = 9 at t = 0\.2 s is not a channel 0\.\.6"):
        evaluate(res)


@pytest.mark.parametrize("column, value, message", [
    ("fdi__sensor", np.nan, r"fdi\.sensor = nan at t = 0\.2 s is not a channel 0\.\.6"),
    ("fdi__sensor", 1.5, r"fdi\.sensor = 1\.5 at t = 0\.2 s is not a channel 0\.\.6"),
    ("fdi__alarm", np.nan, r"fdi\.alarm = nan at t = 0\.2 s is not a Boolean \(0 or 1\)"),
    ("fdi__alarm", 2.0, r"fdi\.alarm = 2 at t = 0\.2 s is not a Boolean \(0 or 1\)"),
    ("sensors__fault_active[3]", 0.5, r"sensors\.fault_active\[3\] = 0\.5 at t = 0\.2 s is not a Boolean"),
])
def test_a_verdict_or_truth_that_is_not_a_value_of_its_type_is_refused(column, value, message):
    """Thresholded at 0.5, a NaN alarm read as no alarm and a sensor of 1.5 as channel 2, silently
    (a NaN sensor was reported as -9223372036854775808)."""
    res = modified(paper_pattern(), **{column: lambda s: np.where(np.arange(len(s)) == 20, value, s)})
    with pytest.raises(EvaluateError, match=message):
        evaluate(res)


@pytest.mark.parametrize("kwargs, message", [
    (dict(sustain=0), r"--sustain 0 must be a positive integer"),
    (dict(startup=-1), r"--startup -1 must be a time >= 0 s"),
    (dict(post_window=float("nan")), r"--post-window nan must be a time >= 0 s"),
    (dict(visible_k=0), r"--visible-k 0 must be a positive number of noise stds"),
    (dict(settle=-0.1), r"--settle -0.1 must be a time >= 0 s"),
])
def test_bad_rules(kwargs, message):
    with pytest.raises(EvaluateError, match=message):
        Rules(**kwargs)


def test_bad_sigma():
    with pytest.raises(EvaluateError, match=r"--sigma needs 6 positive noise stds"):
        evaluate(paper_pattern(), sigma=[1, 2])


def test_cli_prints_the_table_and_json(tmp_path, capsys):
    import json
    path = paper_pattern().to_parquet(tmp_path / "run.parquet")
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["evaluate", str(path), "--detector", "fdi", "--sustain", "1"])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "detector fdi: 628 samples" in out and "isolation accuracy" in out
    args = parser.parse_args(["evaluate", str(path), "--json", "--post-window", "0.2"])
    assert args.func(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["n_samples"] == N and data["rules"]["post_window"] == 0.2
    assert data["window_samples"]["post"] == 60


@pytest.mark.parametrize("argv, message", [
    (["{missing}"], "missing.csv: results file not found"),
    (["{dir}"], "is a directory, not a results file"),
    (["{run}", "--sigma", "1,x"], "evaluate: --sigma '1,x': expected 6 comma-separated numbers"),
    (["{run}", "--sustain", "0"], "evaluate: --sustain 0 must be a positive integer"),
    (["{run}", "--reference", "nothing"], "--reference nothing: the record has no columns nothing.q[1..2]"),
])
def test_cli_error_is_one_line(tmp_path, capsys, argv, message):
    from cosim.cli import main
    run = paper_pattern().to_csv(tmp_path / "run.csv")
    with_z = modified(paper_pattern(), **{f"sensors__z[{i}]": (lambda c: c) for i in range(1, 7)})
    with_z.to_csv(run)
    fill = {"missing": tmp_path / "missing.csv", "dir": tmp_path, "run": run}
    assert main(["evaluate", *[a.format(**fill) for a in argv]]) == 1
    errors = [l for l in capsys.readouterr().err.splitlines() if "warning" not in l]
    assert len(errors) == 1                                  # one line, no traceback
    assert errors[0].startswith("armcosim: error: ") and message in errors[0]


def test_robust_spread_of_all_columns_at_once_equals_column_by_column():
    from workflows.evaluate import _mad_std, mad_std_columns
    rng = np.random.default_rng(5)
    r = rng.normal(size=(301, 6)) * np.arange(1, 7)
    assert mad_std_columns(r).tolist() == [_mad_std(r[:, c]) for c in range(6)]
    r[:3, 2], r[7, 4] = np.nan, np.inf            # a lagged start, a broken sample: column by column
    got = mad_std_columns(r)
    assert got.tolist() == [_mad_std(r[:, c]) for c in range(6)] and np.isfinite(got).all()


def test_set_figures_equal_their_sample_by_sample_definitions():
    """compute compares the faulty and the named sets as bytes; here the definitions, sample by sample."""
    rng = np.random.default_rng(11)
    n = 400
    truth = np.zeros((n, 6), bool)
    for _ in range(7):                                     # overlapping episodes: one, two, three channels
        c, a = rng.integers(6), rng.integers(n - 20)
        truth[a:a + rng.integers(5, 80), c] = True
    alarm = rng.random(n) < 0.6
    faulty = (rng.random((n, 6)) < 0.3) | (truth & (rng.random((n, 6)) < 0.7))
    sensor = rng.integers(0, 7, n)
    rules = Rules(startup=0.3, settle=0.05)
    for given in (faulty, None):
        m = compute(series(n, truth, alarm, sensor, given), rules=rules)
        named = [set(np.flatnonzero(given[k]) + 1) if given is not None else ({sensor[k]} if sensor[k] else set())
                 for k in range(n)]
        named = [v if alarm[k] else set() for k, v in enumerate(named)]
        true = [set(np.flatnonzero(truth[k]) + 1) for k in range(n)]
        hit = [k for k in range(n) if true[k] and alarm[k]]
        assert m.n_faulty == sum(1 for v in true if v)
        assert m.isolation_accuracy == pytest.approx(sum(named[k] == true[k] for k in hit) / len(hit))
        assert m.healthy_named == pytest.approx(sum(bool(named[k] - true[k]) for k in hit) / len(hit))
        t = np.arange(n) * 0.01
        multi = [len(v) >= 2 for v in true]
        start = [k if multi[k] and (k == 0 or not multi[k - 1]) else None for k in range(n)]
        first, settled = None, []
        for k in range(n):
            first = start[k] if start[k] is not None else (first if multi[k] else None)
            if multi[k] and t[k] >= t[first] + rules.settle - 1e-9:
                settled.append(k)
        assert m.all_named_multi == pytest.approx(sum(alarm[k] and true[k] <= named[k] for k in settled) / len(settled))
        assert m.healthy_named_multi == pytest.approx(sum(bool(named[k] - true[k]) for k in settled) / len(settled))
        confusion = np.zeros((7, 7), int)
        for k in range(n):
            if len(true[k]) <= 1:
                confusion[min(true[k]) if true[k] else 0, sensor[k] if alarm[k] else 0] += 1
        np.testing.assert_array_equal(m.confusion, confusion)
        for c, ch in m.channels.items():
            on = truth[:, c - 1]
            assert ch.samples == on.sum() and ch.detection_rate == pytest.approx((alarm & on).sum() / on.sum())
            assert ch.isolation_accuracy == pytest.approx(sum(c in named[k] for k in np.flatnonzero(alarm & on))
                                                          / (alarm & on).sum())


def test_first_channel_and_runs():
    from workflows.evaluate import first_channel, runs_of
    mask = np.array([[0, 0, 0, 0, 0, 0], [0, 1, 0, 1, 0, 0], [0, 0, 0, 0, 0, 1], [1, 1, 1, 1, 1, 1]], bool)
    assert first_channel(mask).tolist() == [0, 2, 6, 1]
    assert runs_of([1, 1, 0, 1, 0, 0, 1]) == [(0, 2), (3, 4), (6, 7)] and runs_of([0, 0]) == [] and runs_of([]) == []


@pytest.mark.parametrize("rows_per_sample", [1, 10])
def test_given_sample_rows_give_the_same_metrics(rows_per_sample):
    res = paper_pattern(rows_per_sample)
    assert same(evaluate(res, rows=lap_rows(res.time)), evaluate(res))


def test_held_rows_shortcut_equals_the_search():
    """A record of the sample instants and its end point takes the shortcut; the search agrees."""
    from workflows.evaluate import held_rows as held
    for end in (0.0, 0.004, 0.01):                     # end point at, inside or after the next instant
        time = np.concatenate([np.arange(50) * 0.01, [0.49 + end]]) if end else np.arange(51) * 0.01
        rows = lap_rows(time)
        t_k = time[rows]
        last = np.searchsorted(time, t_k + 0.01 - 1e-8, side="left") - 1
        expected = np.where((time[np.maximum(last, 0)] > t_k + 1e-8) & (last > rows), last, rows)
        np.testing.assert_array_equal(held(time, rows), expected)


def test_sustained_start_and_channel_runs_equal_their_definitions():
    """The vectorized forms against a sample-by-sample reading, on random masks of every density."""
    from workflows.evaluate import channel_runs, runs_of
    rng = np.random.default_rng(7)
    for trial in range(300):
        n = int(rng.integers(0, 40))
        hit = rng.random(n) < rng.random()
        for m in (1, 2, 3, 5):
            need = min(m, n)
            expected = next((i for i in range(n - need + 1) if need and hit[i:i + need].all()), None)
            assert sustained_start(hit, m) == expected, (hit.astype(int).tolist(), m)
        truth = rng.random((n, 6)) < rng.random()
        assert channel_runs(truth) == [runs_of(truth[:, c]) for c in range(6)]


def test_columns_read_at_rows_that_changed_since_the_last_read():
    """The stretch shortcut of columns_at trusts only arrays nobody can write to."""
    from workflows.evaluate import columns_at
    res = paper_pattern()
    rows = np.arange(0, 20)
    first = columns_at(res, TRUTH, rows).copy()
    rows[:] = rows[::-1]                               # the same array, now not a stretch
    np.testing.assert_array_equal(columns_at(res, TRUTH, rows), first[::-1])
    frozen = np.arange(5, 25)
    frozen.flags.writeable = False
    np.testing.assert_array_equal(columns_at(res, TRUTH, frozen), columns_at(res, TRUTH, np.arange(5, 25)))
