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


def block_outputs(block, p, Z):
    f = block.outputs_function
    return np.array([np.array(f(0.0, [], [], z, p)).ravel() for z in Z])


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
    lam = np.array([0.045, 0.010, 0.003])                # FIELD-NOTES residual eigenvalues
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


def test_fault_free_alarm_rate_of_a_fitted_model(fitted):
    Z = gaussian(40_000, seed=4) * [1, 2, 3, 4, 5, 6] + [1, -1, 0, 2, 0, 5]
    assert binomial_ok(pca.monitor(fitted, Z)["alarm"].sum(), len(Z), 0.1)


@pytest.mark.parametrize("channel", range(1, 7))
def test_bias_on_one_channel_is_isolated_to_it(channel):
    model = pca.placeholder_model()
    Z = gaussian(2000, seed=10 + channel)
    Z[:, channel - 1] += 3.0                             # 3 channel std
    out = pca.monitor(model, Z)
    assert out["alarm"].mean() > 0.9
    assert (out["sensor"][out["alarm"]] == channel).mean() > 0.9
    # reconstruction removes the bias: the isolated channel comes back to the model
    fixed = out["zhat"][out["sensor"] == channel, channel - 1]
    assert abs(fixed.mean()) < 0.3


def test_zhat_is_z_without_alarm_and_reconstruction_lowers_T_by_DF():
    model = pca.placeholder_model()
    Z = gaussian(3000, seed=5)
    Z[::2, 2] += 2.0
    out = pca.monitor(model, Z)
    quiet = ~out["alarm"]
    assert quiet.any() and out["alarm"].any()
    assert np.array_equal(out["zhat"][quiet], Z[quiet])
    assert np.all(out["sensor"][quiet] == 0)
    rows = np.flatnonzero(out["alarm"])
    after = pca.monitor(model, out["zhat"][rows])
    dfk = out["DF"][rows, out["sensor"][rows] - 1]
    np.testing.assert_allclose(after["T"], out["T"][rows] - dfk, atol=1e-9)
    changed = out["zhat"][rows] != Z[rows]
    assert np.all(changed.sum(axis=1) <= 1)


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


# ---------------------------------------------------------------- the CasADi block
def test_block_equals_numpy_twin(fitted):
    block = fdi_pca_block(fitted)
    p = np.array(block.default_vector("p"))
    Z = gaussian(300, seed=7) * [1, 2, 3, 4, 5, 6] + [1, -1, 0, 2, 0, 5]
    Z[100:200, 3] += 8.0
    y = block_outputs(block, p, Z)
    ref = pca.monitor(fitted, Z)
    names = [v.name for v in block.outputs]
    assert names[:6] == ["alarm", "sensor", "T", "T_limit", "Q", "Q_limit"]
    np.testing.assert_array_equal(y[:, 0].astype(bool), ref["alarm"])
    np.testing.assert_array_equal(y[:, 1].astype(int), ref["sensor"])
    np.testing.assert_allclose(y[:, 2], ref["T"], rtol=1e-10)
    np.testing.assert_allclose(y[:, 4], ref["Q"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(y[:, 6:12], ref["DF"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(y[:, 12:], ref["zhat"], rtol=1e-12, atol=1e-12)
    assert np.all(y[:, 3] == fitted.T_limit) and np.all(y[:, 5] == fitted.Q_limit)
    quiet = y[:, 0] == 0
    assert np.array_equal(y[quiet, 12:], Z[quiet])       # bitwise: zhat == z without alarm


def test_block_parameters_carry_the_model(fitted):
    block = fdi_pca_block(fitted)
    values = dict(zip((v.name for v in block.parameters), block.default_vector("p")))
    assert values.pop("min_visibility") == 1.0      # a detector setting, not fitted
    assert values == fitted.to_parameters()
    assert values["V[2,3]"] == fitted.V[1, 2] and values["Sinv[3,3]"] == fitted.Sinv[2, 2]
    for v in block.parameters + block.outputs:
        assert v.description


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
    names = [v.name for v in block.parameters]
    p = np.array(block.default_vector("p"))
    den = np.einsum("kj,jl,kl->k", fitted.V, fitted.Sinv, fitted.V)
    Z = gaussian(200, seed=12) * fitted.scale + fitted.mean
    Z[:, 3] += 20 * fitted.scale[3]                       # a large fault on channel 4
    p[names.index("min_visibility")] = den[3] * 1.01       # now channel 4 counts as barely visible
    out = block_outputs(block, p, Z)
    sensor, zhat = out[:, 1], out[:, -6:]
    assert np.mean(sensor == 4) > 0.9
    np.testing.assert_array_equal(zhat, Z)                # isolated, but not accommodated
    twin = pca.monitor(fitted, Z, min_visibility=den[3] * 1.01)
    np.testing.assert_array_equal(twin["zhat"], Z)
    p[names.index("min_visibility")] = den[3] * 0.99
    assert not np.allclose(block_outputs(block, p, Z)[:, -6:], Z)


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
def test_fmu_with_fitted_parameters_equals_the_block(fitted, build_block):
    from fmi_harness import harness
    path = build_block("fdi_pca")                        # placeholder defaults inside
    block = fdi_pca_block(fitted)
    p = np.array(block.default_vector("p"))
    Z = gaussian(200, seed=12) * [1, 2, 3, 4, 5, 6] + [1, -1, 0, 2, 0, 5]
    Z[50:120, 1] += 10.0
    ref = block_outputs(block, p, Z)
    names = [v.name for v in block.outputs]
    with harness(path) as h:
        h.setup(**{k.replace(".", "__"): v for k, v in fitted.to_parameters().items()})
        uvr = [h.vr[f"z[{i}]"] for i in range(1, 7)]
        real = [n for n in names if n not in ("alarm", "sensor")]
        rvr = [h.vr[n] for n in real]
        got = np.empty((len(Z), len(names)))
        for k, z in enumerate(Z):
            h.fmu.setReal(uvr, list(z))
            values = dict(zip(real, h.fmu.getReal(rvr)))
            values["alarm"] = h.fmu.getBoolean([h.vr["alarm"]])[0]
            values["sensor"] = h.fmu.getInteger([h.vr["sensor"]])[0]
            got[k] = [values[n] for n in names]
            h.fmu.doStep(k * 0.01, 0.01)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    assert set(got[50:120, 1]) >= {2}
    quiet = got[:, 0] == 0
    assert np.array_equal(got[quiet, 12:], Z[quiet])
