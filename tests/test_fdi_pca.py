"""Tests of the PCA fitting maths (models.pca) and the fdi_pca block."""
from __future__ import annotations

import numpy as np
import pytest

from models import pca
from models.fdi_pca import fdi_pca_block


def gaussian(n, seed, model_R=None):
    """Samples of the placeholder distribution (zero mean, correlation R)."""
    R = pca.placeholder_correlation() if model_R is None else model_R
    return np.random.default_rng(seed).multivariate_normal(np.zeros(6), R, size=n)


def binomial_ok(hits, n, alpha, k=4.5):
    return abs(hits / n - alpha) < k * np.sqrt(alpha * (1 - alpha) / n)


@pytest.fixture(scope="module")
def fitted():
    return pca.fit(gaussian(200_000, seed=1) * [1, 2, 3, 4, 5, 6] + [1, -1, 0, 2, 0, 5])


def block_outputs(block, p, Z, ts=0.01):
    """The block over consecutive samples, as an FMU runs it: update, then outputs."""
    zs = np.array(block.default_vector("z"))
    out = []
    for k, z in enumerate(Z):
        zs = np.array(block.update(k * ts, [], zs, z, p)).ravel()
        out.append(np.array(block.outputs_function(k * ts, [], zs, z, p)).ravel())
    return np.array(out)


def with_values(block, **values):
    """The block's default parameter vector with ``values`` (``__`` for ``.``) changed."""
    p = np.array(block.default_vector("p"))
    for name, v in values.items():
        p[block.index("p", name)] = v
    return p


def columns(block, y, *names):
    idx = {v.name: i for i, v in enumerate(block.outputs)}
    return y[:, [idx[n] for n in names]]


ZHAT = [f"zhat[{i}]" for i in range(1, 7)]
FAULTY = [f"faulty[{i}]" for i in range(1, 7)]


# ---------------------------------------------------------------- the fitted geometry
def test_parity_matrix_is_orthonormal_and_orthogonal_to_kept_loadings(fitted):
    V, P = fitted.V, fitted.P
    assert V.shape == (6, 3) and P.shape == (6, 3)
    np.testing.assert_allclose(V.T @ V, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(P.T @ V, 0, atol=1e-12)
    np.testing.assert_allclose(fitted.S, np.diag(fitted.eigenvalues[3:]), atol=1e-12)
    assert np.all(np.diff(fitted.eigenvalues) <= 0)


def test_fit_recovers_the_distribution(fitted):
    np.testing.assert_allclose(fitted.mean, [1, -1, 0, 2, 0, 5], atol=0.05)
    np.testing.assert_allclose(fitted.scale, [1, 2, 3, 4, 5, 6], rtol=0.01)
    truth = np.linalg.eigvalsh(pca.placeholder_correlation())[::-1]
    np.testing.assert_allclose(fitted.eigenvalues, truth, rtol=0.02)
    assert fitted.explained == pytest.approx(truth[:3].sum() / 6, rel=1e-3)


def test_fit_is_reproducible_to_the_sign():
    a = pca.fit(gaussian(5000, seed=2))
    b = pca.fit(gaussian(5000, seed=2)[::-1])          # same data, other order
    np.testing.assert_allclose(a.loadings, b.loadings, atol=1e-10)


def test_chi2_limit_matches_tables():
    assert pca.chi2_limit(3, 0.1) == pytest.approx(6.2514, abs=1e-4)
    assert pca.chi2_limit(3, 0.01) == pytest.approx(11.3449, abs=1e-4)


@pytest.mark.parametrize("alpha, rel", [(0.1, 0.02), (0.01, 0.08)])
def test_jackson_mudholkar_limit_against_monte_carlo(alpha, rel):
    # the approximation is conservative in the far tail when one eigenvalue dominates
    lam = np.array([0.045, 0.010, 0.003])                # the paper's residual eigenvalues (docs/NOTES.md)
    q = (np.random.default_rng(0).normal(size=(1_000_000, 3)) ** 2) @ lam
    exact = np.quantile(q, 1 - alpha)
    limit = pca.jackson_mudholkar_limit(lam, alpha)
    assert limit == pytest.approx(exact, rel=rel)
    assert limit >= exact * 0.99


# ---------------------------------------------------------------- online behaviour (numpy twin)
@pytest.mark.parametrize("alpha", [0.1, 0.01])
def test_fault_free_alarm_rate_is_alpha(alpha):
    model = pca.placeholder_model(alpha=alpha)          # the population model: exact chi-square
    Z = gaussian(40_000, seed=3)
    out = pca.monitor(model, Z)
    assert binomial_ok(out["alarm"].sum(), len(Z), alpha)
    assert binomial_ok((out["Q"] > model.Q_limit).sum(), len(Z), alpha, k=8)
    # for a given channel k, T - DF_k is chi-square(r - 1): T1 (the best channel) stays below its limit
    # more often, so a single fault is taken for a pair in at most a share alpha of its samples
    assert binomial_ok((out["T"] - out["DF"][:, 2] > model.T1_limit).sum(), len(Z), alpha)
    assert (out["T1"] > model.T1_limit).mean() < alpha


def test_fault_free_alarm_rate_of_a_fitted_model(fitted):
    Z = gaussian(40_000, seed=4) * [1, 2, 3, 4, 5, 6] + [1, -1, 0, 2, 0, 5]
    assert binomial_ok(pca.monitor(fitted, Z)["alarm"].sum(), len(Z), 0.1)


def test_Q_is_the_unwhitened_parity_statistic(fitted):
    Z = gaussian(500, seed=13) * [1, 2, 3, 4, 5, 6] + [1, -1, 0, 2, 0, 5]
    zn = (Z - fitted.mean) / fitted.scale
    p = zn @ fitted.V
    res = zn - zn @ fitted.P @ fitted.P.T
    Q = pca.monitor(fitted, Z)["Q"]
    np.testing.assert_allclose(Q, np.einsum("ij,ij->i", p, p), rtol=1e-12)
    np.testing.assert_allclose(Q, np.einsum("ij,ij->i", res, res), rtol=1e-9)


@pytest.mark.parametrize("channel", range(1, 7))
def test_bias_on_one_channel_is_isolated_to_it(channel):
    model = pca.placeholder_model()
    Z = gaussian(2000, seed=10 + channel)
    Z[:, channel - 1] += 3.0                             # 3 channel std
    out = pca.monitor(model, Z, max_correction=np.inf)
    assert out["alarm"].mean() > 0.9
    assert (out["sensor"][out["alarm"]] == channel).mean() > 0.9
    assert np.array_equal(out["faulty"][out["alarm"] & ~(out["T1"] > model.T1_limit)],
                          np.eye(6, dtype=bool)[out["sensor"][out["alarm"] & ~(out["T1"] > model.T1_limit)] - 1])
    # accommodation removes the bias: the accommodated channel comes back to the model
    acc = out["accommodated"]
    assert acc.mean() > 0.5
    assert abs(out["zhat"][acc, channel - 1].mean()) < 0.3


def test_zhat_is_z_unless_accommodated_and_reconstruction_lowers_T_by_DF():
    model = pca.placeholder_model()
    Z = gaussian(3000, seed=5)
    Z[:, 2] += 2.0
    out = pca.monitor(model, Z, max_correction=np.inf)
    acc = out["accommodated"]
    assert acc.any() and (~acc).any()
    assert np.array_equal(out["zhat"][~acc], Z[~acc])
    assert np.all(out["sensor"][~out["alarm"]] == 0)
    rows = np.flatnonzero(acc)
    after = pca.monitor(model, out["zhat"][rows])
    dfk = out["DF"][rows, out["sensor"][rows] - 1]
    np.testing.assert_allclose(after["T"], out["T"][rows] - dfk, atol=1e-9)
    changed = out["zhat"][rows] != Z[rows]
    assert np.all(changed.sum(axis=1) == 1)


def test_DF_is_the_glr_of_a_shift_along_the_channel():
    model = pca.placeholder_model()
    z = gaussian(1, seed=6)[0]
    out = pca.monitor(model, z)
    for k in range(6):
        shifts = np.linspace(-5, 5, 20001)
        Zs = np.tile(z, (len(shifts), 1))
        Zs[:, k] -= shifts
        best = pca.monitor(model, Zs)["T"].min()
        assert out["T"][0] - best == pytest.approx(out["DF"][0, k], abs=1e-6)


# ---------------------------------------------------------------- safe accommodation
def test_accommodation_waits_for_a_consistent_isolation():
    model = pca.placeholder_model()
    Z = gaussian(400, seed=14)
    Z[100:, 3] += 6.0
    out = pca.monitor(model, Z, confirm=3)
    first = np.flatnonzero(out["accommodated"])[0]
    assert first >= 102                                   # three samples naming channel 4 first
    assert np.all(out["sensor"][first - 2:first + 1] == 4)
    # every accommodated sample follows at least two more naming the same channel
    for k in np.flatnonzero(out["accommodated"]):
        assert out["sensor"][k - 2] == out["sensor"][k - 1] == out["sensor"][k]


def test_a_flipping_isolation_falls_back_to_raw_z():
    model = pca.placeholder_model()
    Z = gaussian(300, seed=15)
    Z[50:, 1] += np.where(np.arange(250) % 2 == 0, 6.0, 0.0)   # channel 2 on every other sample,
    Z[50:, 4] += np.where(np.arange(250) % 2 == 1, 6.0, 0.0)   # channel 5 on the others
    out = pca.monitor(model, Z)
    flips = out["sensor"][50:]
    assert set(flips[out["alarm"][50:]]) >= {2, 5}
    assert not out["accommodated"][50:].any()
    np.testing.assert_array_equal(out["zhat"], Z)


def test_correction_is_bounded():
    model = pca.placeholder_model()
    Z = gaussian(200, seed=16)
    Z[:, 2] += 30.0                                       # a reconstruction of about 30 stds
    out = pca.monitor(model, Z, max_correction=2.0)
    acc = out["accommodated"]
    assert acc.mean() > 0.7 and np.all(out["sensor"][acc] == 3)
    np.testing.assert_allclose(np.abs(Z[acc, 2] - out["zhat"][acc, 2]), 2.0 * model.scale[2])


def test_a_reconstruction_the_other_channels_contradict_is_not_used():
    model = pca.placeholder_model()
    Z = gaussian(400, seed=17)
    Z[:, 1] += 5.0
    Z[:, 2] -= 5.0                                        # two faults: one reconstruction cannot explain them
    out = pca.monitor(model, Z)
    assert out["alarm"].mean() > 0.95
    assert np.mean(out["T1"] > model.T1_limit) > 0.8
    assert not out["accommodated"][out["T1"] > model.T1_limit].any()
    assert out["accommodated"].mean() < 0.2


def test_faulty_marks_both_channels_of_two_faults():
    model = pca.placeholder_model()
    Z = gaussian(400, seed=2)
    Z[:, 1] += 5.0
    Z[:, 2] -= 5.0
    out = pca.monitor(model, Z)
    both = out["faulty"][:, 1] & out["faulty"][:, 2]
    others = np.delete(out["faulty"], [1, 2], axis=1).any(axis=1)
    assert both.mean() > 0.85 and others.mean() < 0.05
    assert set(out["sensor"][both]) <= {2, 3}            # sensor stays the most likely single one


def test_holdoff_and_accommodate_false():
    model = pca.placeholder_model()
    Z = gaussian(300, seed=18)
    Z[:, 0] += 5.0
    out = pca.monitor(model, Z, holdoff=1.0, accommodate=False)
    assert not out["alarm"][:100].any() and out["alarm"][100:].mean() > 0.9
    assert not out["faulty"][:100].any() and np.all(out["sensor"][:100] == 0)
    np.testing.assert_array_equal(out["zhat"], Z)


# ---------------------------------------------------------------- dynamic PCA, empirical threshold
def ar_runs(n_runs, n, seed, phi=0.95):
    """Runs of a 6-channel signal: the placeholder factors, each an AR(1) process in time."""
    rng = np.random.default_rng(seed)
    runs = []
    for _ in range(n_runs):
        f = np.zeros((n, 3))
        e = rng.normal(size=(n, 3)) * np.sqrt(1 - phi**2)
        for k in range(1, n):
            f[k] = phi * f[k - 1] + e[k]
        runs.append(f @ pca.PLACEHOLDER_LOADINGS.T + rng.normal(size=(n, 6)) * np.sqrt(pca.PLACEHOLDER_NOISE))
    return runs


def test_lags_zero_is_the_static_fit():
    runs = ar_runs(3, 500, seed=20)
    a, b = pca.fit(np.vstack(runs)), pca.fit(runs, lags=0)
    np.testing.assert_allclose(a.loadings, b.loadings, atol=1e-12)
    assert a.to_parameters() == pytest.approx(b.to_parameters())
    assert a.lags == 0 and a.n_aug == 6


def test_dynamic_pca_stacks_lags_within_runs():
    runs = ar_runs(4, 800, seed=21)
    model = pca.fit(runs, dp=6, lags=1)
    assert (model.n_aug, model.r, model.n_samples) == (12, 6, 4 * 799)
    X = np.vstack([pca.stack((z - model.mean) / model.scale, 1) for z in runs])
    np.testing.assert_allclose(model.eigenvalues, np.sort(np.linalg.eigvalsh(np.cov(X, rowvar=False)))[::-1],
                               rtol=1e-9)
    # the lagged copies are strongly correlated: 6 components carry almost all of the variance
    assert model.explained > 0.95
    test = ar_runs(1, 4000, seed=22)[0]
    out = pca.monitor(model, test)
    assert binomial_ok(out["alarm"][1:].sum(), len(test) - 1, 0.1, k=6)
    with pytest.raises(ValueError, match=r"lags=3 must be an integer 0\.\.2"):
        pca.fit(runs, lags=3)


def test_empirical_threshold_holds_its_false_alarm_rate():
    model = pca.placeholder_model(alpha=0.01)
    # a heavier-tailed residual than the chi-square assumes: the nominal alpha is off, the fitted quantile is not
    heavy = lambda n, seed: gaussian(n, seed) * np.random.default_rng(seed + 1).standard_t(4, size=(n, 1)) / np.sqrt(2)  # noqa: E731
    nominal = pca.monitor(model, heavy(20_000, 30))["alarm"].mean()
    assert nominal > 0.03                                  # five times the stated 1 %
    cal = pca.calibrate(model, [heavy(20_000, 31)], far=0.01)
    assert cal.threshold == "empirical" and cal.far == 0.01
    out = pca.monitor(cal, heavy(20_000, 32))
    assert binomial_ok(out["alarm"].sum(), 20_000, 0.01)
    with pytest.raises(ValueError, match=r"50 held-out samples are too few to place a threshold at a "
                                         r"false-alarm rate of 0\.001 \(need at least 1000\)"):
        pca.calibrate(model, [gaussian(50, 1)], far=0.001)


# ---------------------------------------------------------------- the CasADi block
def test_block_equals_numpy_twin(fitted):
    block = fdi_pca_block(fitted)
    p = np.array(block.default_vector("p"))
    Z = gaussian(300, seed=7) * [1, 2, 3, 4, 5, 6] + [1, -1, 0, 2, 0, 5]
    Z[100:200, 3] += 8.0
    Z[220:260, [1, 2]] += [10.0, -15.0]
    y = block_outputs(block, p, Z)
    ref = pca.monitor(fitted, Z)
    names = [v.name for v in block.outputs]
    assert names[:6] == ["alarm", "sensor", "T", "T_limit", "Q", "Q_limit"]
    assert names[12:18] == ZHAT and names[18:] == FAULTY
    np.testing.assert_array_equal(y[:, 0].astype(bool), ref["alarm"])
    np.testing.assert_array_equal(y[:, 1].astype(int), ref["sensor"])
    np.testing.assert_allclose(y[:, 2], ref["T"], rtol=1e-10)
    np.testing.assert_allclose(y[:, 4], ref["Q"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(y[:, 6:12], ref["DF"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(y[:, 12:18], ref["zhat"], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(y[:, 18:].astype(bool), ref["faulty"])
    assert ref["accommodated"].any() and ref["faulty"][220:260].sum(axis=1).max() == 2
    assert np.all(y[:, 3] == fitted.T_limit) and np.all(y[:, 5] == fitted.Q_limit)
    quiet = ~ref["accommodated"]
    assert np.array_equal(y[quiet, 12:18], Z[quiet])     # bitwise: zhat == z unless accommodated


def test_block_with_lags_and_settings_equals_numpy_twin():
    runs = ar_runs(3, 600, seed=23)
    model = pca.calibrate(pca.fit(runs, dp=7, lags=2), ar_runs(2, 600, seed=24), far=0.02)
    block = fdi_pca_block(model)
    settings = dict(holdoff=0.3, confirm=2, max_correction=1.5, min_visibility=0.5)
    p = with_values(block, **settings)
    Z = ar_runs(1, 300, seed=25)[0]
    Z[150:, 4] += 3.0
    y = block_outputs(block, p, Z)
    ref = pca.monitor(model, Z, **settings)
    for name, key in (("alarm", "alarm"), ("sensor", "sensor")):
        np.testing.assert_array_equal(columns(block, y, name)[:, 0], ref[key])
    np.testing.assert_allclose(columns(block, y, "T")[:, 0], ref["T"], rtol=1e-9)
    np.testing.assert_allclose(columns(block, y, *ZHAT), ref["zhat"], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(columns(block, y, *FAULTY).astype(bool), ref["faulty"])
    assert not ref["alarm"][:30].any() and ref["accommodated"].any()


def test_accommodate_false_gives_zhat_equal_to_z_exactly(fitted):
    block = fdi_pca_block(fitted)
    Z = gaussian(200, seed=26) * fitted.scale + fitted.mean
    Z[50:, 3] += 6 * fitted.scale[3]
    on = block_outputs(block, with_values(block, accommodate=1), Z)
    off = block_outputs(block, with_values(block, accommodate=0), Z)
    assert not np.array_equal(columns(block, on, *ZHAT), Z)
    assert np.array_equal(columns(block, off, *ZHAT), Z)                       # bit for bit
    np.testing.assert_array_equal(off[:, :12], on[:, :12])                     # detection unchanged


def test_block_parameters_carry_the_model(fitted):
    block = fdi_pca_block(fitted)
    values = dict(zip((v.name for v in block.parameters), block.default_vector("p")))
    settings = {n: values.pop(n) for n in ("Ts", "holdoff", "accommodate", "confirm", "max_correction",
                                            "min_visibility")}
    assert settings == {"Ts": 0.01, "holdoff": 0.0, "accommodate": 1.0, "confirm": 3.0,
                        "max_correction": 2.0, "min_visibility": 1.0}   # detector settings, not fitted
    assert values == fitted.to_parameters()
    assert values["V[2,3]"] == fitted.V[1, 2] and values["Sinv[3,3]"] == fitted.Sinv[2, 2]
    assert values["V[7,1]"] == 0.0 and values["Sinv[4,4]"] == 0.0             # zero padding
    for v in block.parameters + block.outputs:
        assert v.description
    by_name = {v.name: v for v in block.parameters}
    assert by_name["accommodate"].type == "Boolean" and by_name["accommodate"].tunable
    assert [v.type for v in block.outputs if v.name.startswith("faulty")] == ["Boolean"] * 6


def test_placeholder_is_flagged():
    assert "PLACEHOLDER" in fdi_pca_block().description
    assert "PLACEHOLDER" not in fdi_pca_block(pca.placeholder_model()).description


def test_other_parameter_values_change_the_detector(fitted):
    block = fdi_pca_block()                              # placeholder defaults
    p = np.array([fitted.to_parameters().get(v.name, v.start) for v in block.parameters])
    Z = gaussian(50, seed=8) * [1, 2, 3, 4, 5, 6] + [1, -1, 0, 2, 0, 5]
    np.testing.assert_allclose(block_outputs(block, p, Z)[:, 2], pca.monitor(fitted, Z)["T"], rtol=1e-10)


def test_accommodation_is_withheld_for_a_channel_the_parity_space_barely_sees(fitted):
    block = fdi_pca_block(fitted)
    den = np.einsum("kj,jl,kl->k", fitted.V, fitted.Sinv, fitted.V)
    Z = gaussian(200, seed=12) * fitted.scale + fitted.mean
    Z[:, 3] += 1.5 * fitted.scale[3]                      # a fault on channel 4
    out = block_outputs(block, with_values(block, min_visibility=den[3] * 1.01), Z)
    sensor, zhat = columns(block, out, "sensor")[:, 0], columns(block, out, *ZHAT)
    assert np.mean(sensor == 4) > 0.9
    np.testing.assert_array_equal(zhat, Z)                # isolated, but not accommodated
    twin = pca.monitor(fitted, Z, min_visibility=den[3] * 1.01)
    np.testing.assert_array_equal(twin["zhat"], Z)
    assert not np.allclose(columns(block, block_outputs(block, with_values(block, min_visibility=den[3] * 0.99),
                                                        Z), *ZHAT), Z)


# ---------------------------------------------------------------- user errors
def test_constant_channel_is_refused():
    Z = gaussian(100, seed=9)
    Z[:, 4] = 2.5
    with pytest.raises(ValueError, match=r"channel 5 is constant in the fitting data"):
        pca.fit(Z)


@pytest.mark.parametrize("kwargs, message", [
    ({"dp": 6}, r"dp=6 must be between 1 and 5 \(m=6 channels\)"),
    ({"dp": 0}, r"dp=0 must be between 1 and 5"),
    ({"alpha": 1.5}, r"alpha=1\.5 must lie strictly between 0 and 1"),
    ({"lags": -1}, r"lags=-1 must be an integer 0\.\.2"),
])
def test_bad_fit_options(kwargs, message):
    with pytest.raises(ValueError, match=message):
        pca.fit(gaussian(100, seed=9), **kwargs)


def test_too_few_samples_and_dependent_channels():
    with pytest.raises(ValueError, match=r"need an \(n x m\) sample matrix with n > m, got shape \(6, 6\)"):
        pca.fit(gaussian(6, seed=1))
    Z = gaussian(100, seed=1)
    Z[:, 5] = Z[:, 0] + Z[:, 1]
    with pytest.raises(ValueError, match=r"channels are linearly dependent"):
        pca.fit(Z)


# ---------------------------------------------------------------- the FMU
def fmu_run(path, parameters, Z, names):
    from fmi_harness import harness
    with harness(path) as h:
        h.setup(**{k.replace(".", "__"): v for k, v in parameters.items()})
        uvr = [h.vr[f"z[{i}]"] for i in range(1, 7)]
        got = np.empty((len(Z), len(names)))
        for k, z in enumerate(Z):
            h.fmu.setReal(uvr, list(z))
            got[k] = [float(v) for v in h.get(*names)]
            h.fmu.doStep(k * 0.01, 0.01)
    return got


def test_fmu_with_fitted_parameters_equals_the_block(fitted, build_block):
    path = build_block("fdi_pca")                        # placeholder defaults inside
    block = fdi_pca_block(fitted)
    Z = gaussian(200, seed=12) * [1, 2, 3, 4, 5, 6] + [1, -1, 0, 2, 0, 5]
    Z[50:120, 1] += 10.0
    ref = block_outputs(block, np.array(block.default_vector("p")), Z)
    names = [v.name for v in block.outputs]
    got = fmu_run(path, fitted.to_parameters(), Z, names)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    assert set(got[50:120, 1]) >= {2}
    off = fmu_run(path, fitted.to_parameters() | {"accommodate": False}, Z, ZHAT)
    assert np.array_equal(off, Z)                        # accommodate=false: zhat == z exactly
