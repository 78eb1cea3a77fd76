"""The paper's fixed-feed results, reproduced by the time-domain simulator (issue 3)."""

import csv

import pytest

from eval import paper
from eval.reproduce import admissible_gain, comparison, main, monotone, run_grid


@pytest.fixture(scope="module")
def corners():
    rows = []
    for s, h in (paper.LOW, paper.HIGH):
        rows += run_grid([s], [h], ("traditional", "dual"), progress=False, workers=2)
    return rows


FITTED = [(q, d) for q in paper.TARGETS for d in ("traditional", "dual") if (q, d) != ("dd_max_um", "dual")]


@pytest.mark.parametrize("quantity,drive", FITTED)
def test_corner_within_paper_band(corners, quantity, drive):
    for c in comparison(corners):
        if c["quantity"] == quantity and c["drive"] == drive:
            assert abs(c["rel_err"]) <= c["tol"], c


def test_dual_dd_max_is_reported_below_paper(corners):
    # documented miss (see report.md): the geometric ripple through the column inertia gives
    # a smaller dd_max than the paper's; this pins the prediction so a change is noticed
    for c in comparison(corners):
        if c["quantity"] == "dd_max_um" and c["drive"] == "dual":
            assert 0.1 < c["ours"] / c["paper"] < 1.0


def test_traditional_peak_at_low_corner_is_at_admissible(corners):
    r = next(r for r in corners if r["drive"] == "traditional" and (r["feed_mm_s"], r["depth_mm"]) == paper.LOW)
    assert r["peak_deviation_um"] == pytest.approx(paper.PEAK_TRAD_LOW_UM, rel=0.05)


def test_dual_admissible_at_high_corner_with_wide_margin(corners):
    r = next(r for r in corners if r["drive"] == "dual" and (r["feed_mm_s"], r["depth_mm"]) == paper.HIGH)
    assert r["peak_deviation_um"] < 0.01 * paper.ADMISSIBLE_UM


@pytest.mark.slow
def test_full_grid_monotone_admissible_sets_and_gain(tmp_path):
    rows = run_grid(paper.FEEDS_MM_S, paper.DEPTHS_MM, ("traditional", "dual"), progress=False)
    for drive in ("traditional", "dual"):
        assert monotone(rows, drive) == (True, True)
    for r in rows:
        if r["drive"] == "traditional" and (r["feed_mm_s"], r["depth_mm"]) != paper.LOW:
            assert r["peak_deviation_um"] > paper.ADMISSIBLE_UM
    g = admissible_gain(rows, paper.ADMISSIBLE_UM)
    assert g["traditional"]["admissible"] == [paper.LOW]
    assert g["gain"] == pytest.approx(paper.GAIN, rel=1e-9)


def test_cli_writes_all_outputs(tmp_path):
    # a short pass keeps it fast; the outputs and their columns are what is checked here
    assert main(["--out", str(tmp_path), "--length-mm", "4", "--no-progress"]) == 0
    for name in ("fixed_feed.csv", "fig3_traditional.png", "fig4_dual.png", "fig_deviation_x.png",
                 "fig_gain.png", "report.md"):
        assert (tmp_path / name).stat().st_size > 0
    with open(tmp_path / "fixed_feed.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 36
    for col in ("drive", "feed_mm_s", "depth_mm", "d_um", "dd_max_um", "peak_deviation_um",
                "force_y_mean_n", "stiffness_n_per_m", "mrr_mm3_s"):
        assert col in rows[0]
    assert not list(tmp_path.glob(".*"))     # no temporary files left behind
    assert "Calibrated parameters" in (tmp_path / "report.md").read_text()


def test_cli_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--length-mm", "-1"])
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--workers", "0"])


def test_atomic_write_gives_the_usual_file_mode(tmp_path):
    import os
    import stat

    from millenv.io import atomic_write_text
    atomic_write_text(tmp_path / "a.txt", "x")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o666 & ~umask
