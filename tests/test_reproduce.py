"""``armcosim reproduce``: artefacts of a shortened run, the PD row and the paper's claims on a full lap."""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from standin_params import private_build_root
from workflows import paper_table
from workflows.figures import FIGURES


@pytest.fixture(scope="module")
def build_root(tmp_path_factory):
    """A private build root (FMUs from the shared build cache, fitted sets made here)."""
    with private_build_root(tmp_path_factory) as root:
        yield root


@pytest.fixture(scope="module")
def quick(build_root, tmp_path_factory):
    """One shortened reproduce run (2 s), shared by the artefact tests."""
    from workflows.reproduce import reproduce
    out = tmp_path_factory.mktemp("paper")
    return reproduce(out, quick=True)


def _lap(name):
    import cosim
    res = cosim.load(name).simulate(stop_time=6.28, progress=False, timing=False)
    return paper_table.tracking_row(name, res, 6.28)


# ------------------------------------------------------------ definitions
def test_last_sample_of_the_lap_is_sample_627():
    assert paper_table.last_sample_time(6.28) == pytest.approx(6.27, abs=1e-12)
    assert paper_table.last_sample_time(2.0) == pytest.approx(1.99, abs=1e-12)
    assert paper_table.last_sample_time(2.005) == pytest.approx(2.0, abs=1e-12)
    assert paper_table.transient_cut(6.28) == 1.0
    assert paper_table.transient_cut(1.0) == 0.5


@pytest.mark.parametrize("final, expected", [
    ((7.50, 2.77), "match"),
    ((-0.30, -0.60), "within 2x"),
    ((0.001, -0.40), "differs >2x; sign differs"),
    ((-0.02, -0.03), "differs >2x"),
])
def test_verdict(final, expected):
    paper = (7.5256, 2.7662) if final[0] > 1 else (-0.1913, -0.3656)
    row = paper_table.Row("x", final=final, rms=(1.0, 1.0), paper=paper)
    assert paper_table.verdict(row) == expected


def test_claims_flag_a_pd_row_that_is_not_worst():
    rows = {n: paper_table.Row(n, final=(v, v), rms=(v, v))
            for n, v in (("pd", 1.0), ("ct_exact", 0.01), ("ct_mismatch", 0.5), ("adaptive", 0.05),
                         ("nn", 0.05))}
    claims = {c.key: c for c in paper_table.paper_claims(rows)}
    assert set(claims) == {c.key for c in paper_table.CLAIMS}
    assert claims["pd_worst"].holds is False and "2 x the next worst (ct_mismatch" in claims["pd_worst"].detail
    assert claims["mismatch_worse"].holds is True
    assert claims["adaptive_beats_ct_exact"].holds is False and claims["adaptive_as_good_as_nn"].holds is True
    summary = paper_table.claims_summary(list(claims.values()))
    assert summary.startswith(f"{sum(c.holds for c in claims.values())} of 8 of the paper's claims hold; not: ")


def test_a_claim_without_its_rows_is_not_decided():
    rows = {"pd": paper_table.Row("pd", final=(1.0, 1.0), rms=(1.0, 1.0))}
    claims = {c.key: c for c in paper_table.paper_claims(rows)}
    assert claims["ct_exact_beats_pd"].holds is None and "no result for ct_exact" in claims["ct_exact_beats_pd"].detail
    assert "yes" not in paper_table.claims_markdown([claims["ct_exact_beats_pd"]]).split("\n", 2)[2]


# ------------------------------------------------------------ a shortened run
def test_quick_run_writes_every_artefact(quick):
    out = quick.out_dir
    for name in ["table.md", "table.csv", "sensitivity.csv", "report.md", *FIGURES]:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in report
    assert "shortened run" in report and "armcosim reproduce" in report
    with open(out / "table.csv", newline="") as fh:
        rows = {r["scenario"]: r for r in csv.DictReader(fh)}
    assert set(paper_table.PAPER) <= set(rows)
    assert {"fdi_paper", "fdi_model", "fdi_closed_loop", "fdi_closed_loop/raw_z"} <= set(rows)
    assert float(rows["pd"]["t_last_s"]) == pytest.approx(1.99)
    assert float(rows["pd"]["paper_e1_deg"]) == paper_table.PAPER["pd"][0]   # reference column
    assert rows["pd"]["final_e1_deg"] != rows["pd"]["paper_e1_deg"]          # ours is measured


def test_quick_run_figures_open_and_are_not_blank(quick):
    from PIL import Image
    for name in FIGURES:
        with Image.open(quick.out_dir / name) as im:
            assert im.format == "PNG" and im.size[0] >= 500 and im.size[1] >= 300, (name, im.size)
            colors = im.convert("L").getcolors(maxcolors=1 << 16)
            assert colors is not None and len(colors) > 20, f"{name} looks blank"


def test_quick_run_report_states_the_claims_and_what_the_figures_show(quick):
    report = (quick.out_dir / "report.md").read_text()
    assert "### The paper's claims about its controllers" in report
    assert paper_table.claims_summary(quick.claims) in report
    for claim in paper_table.CLAIMS:
        assert f"| {claim.text} |" in report
    assert "ranking ok" not in report and "informative" not in report
    assert "## What the figures show" in report and "fig. 8, fdi_paper without faults" in report


def test_quick_run_reports_fdi_metrics_and_training(quick):
    assert quick.metrics["fdi_paper (fdi_pca, alpha 0.1)"] is not None
    assert "fdi_paper (fdi_pca, alpha 0.01)" in quick.metrics
    assert np.allclose(quick.training["trained theta"], [1, 1, 1, 3, 3], atol=1e-6)


def test_raw_z_run_feeds_the_controller_the_measurements(quick):
    """fdi_closed_loop/raw_z is fdi.accommodate = false: zhat is z exactly."""
    from workflows.reproduce import RAW
    run = quick.runs[RAW]
    assert any(s.startswith("fdi.accommodate = ") for s in run.sets)
    res = run.results
    for k in range(1, 5):
        np.testing.assert_array_equal(res[f"fdi.zhat[{k}]"], res[f"sensors.z[{k}]"])


def test_cli_errors_are_one_line(build_root, tmp_path, capsys):
    from cosim.cli import main
    bad = tmp_path / "file.txt"
    bad.write_text("x")
    assert main(["reproduce", "--out", str(bad), "--no-train", "--no-fit"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("armcosim: error: reproduce: --out") and "is a file" in err[-1]
    assert main(["reproduce", "--out", str(tmp_path / "o"), "--stop-time", "0"]) == 1
    assert "must exceed one sample" in capsys.readouterr().err


# ------------------------------------------------------------ the full lap
def test_pd_row_matches_the_paper_on_the_full_lap(build_root, quick):
    row = _lap("pd")
    assert row.t_last == pytest.approx(6.27)
    for ours, paper in zip(row.final, paper_table.PAPER["pd"]):
        assert abs(ours - paper) <= paper_table.MATCH_TOL, (row.final, paper_table.PAPER["pd"])


def test_the_claims_we_explain_hold_on_the_full_lap(build_root, quick):
    """docs/REPRODUCTION.md: every claim holds except the two that rank adaptation above the exact
    computed-torque controller (zero error when nothing disturbs it)."""
    rows = {n: _lap(n) for n in paper_table.RANKED}          # nn uses the set trained by `quick`
    claims = {c.key: c for c in paper_table.paper_claims(rows)}
    assert all(math.isfinite(r.rms_norm) for r in rows.values())
    for key in ("pd_worst", "ct_exact_beats_pd", "mismatch_worse", "adaptive_beats_pd", "adaptive_beats_ct_mismatch"):
        assert claims[key].holds and claims[key].holds_final, (key, claims[key].detail, claims[key].detail_final)
    assert claims["adaptive_as_good_as_nn"].holds, claims["adaptive_as_good_as_nn"].detail
    for key in ("nn_beats_ct_exact", "adaptive_beats_ct_exact"):
        assert claims[key].holds is False, (key, claims[key].detail)


def test_quick_run_keeps_its_short_fit_out_of_the_build_root(build_root, quick):
    own = quick.out_dir / "build" / "params"
    assert {p.name for p in own.glob("*.ssv")} == {"nn_theta.ssv", "fdi_pca.ssv", "fdi_model.ssv"}
    assert quick.fit.path.resolve() == (own / "fdi_pca.ssv").resolve()
    assert build_root.resolve() not in quick.fit.path.resolve().parents
