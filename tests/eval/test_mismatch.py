"""eval.mismatch: bad input refused before any pass, the table's rule on synthetic rows (the
uncuttable passes apart, the true-plant reference, the worst seeds), and a short real matrix."""

from __future__ import annotations

import pytest

from eval.mismatch import CASES, case_dir, main, mismatch_table, run_mismatch


@pytest.mark.parametrize("kw, msg", [({"drive": "hybrid"}, r"drive must be one of \['traditional', 'dual'\], got 'hybrid'"),
                                     ({"cases": ["k_f_scale"]}, r"mismatch"),
                                     ({"cases": ["nominal", "nominal"]}, r"cases must be distinct"),
                                     ({"cases": []}, r"cases must be a non-empty list"),
                                     ({"baselines": ["Oracle2"]}, r"baselines must be a subset of .*'FilterMPC'"),
                                     ({"baselines": ["FilterMPC"]}, r"need the filter's settings"),
                                     ({"seeds": [-1]}, r"seeds\[0\] must be an integer")])
def test_bad_input_is_refused_before_any_pass(tmp_path, kw, msg):
    args = {"drive": "traditional", **kw}
    with pytest.raises(ValueError, match=msg):
        run_mismatch(tmp_path / "m", args.pop("drive"), **args, progress=False)
    assert not (tmp_path / "m").exists() or not any((tmp_path / "m").iterdir())


def test_cases_and_folders():
    assert CASES[0] == "nominal" and len(CASES) == 6
    assert case_dir("gear_stiffness_scale=0.85,k_f_scale=1.15") == "gear_stiffness_scale-0.85_k_f_scale-1.15"
    assert case_dir("nominal") == "nominal"


def _row(policy, seed, mrr=None, cycle=10.0, viol=0.0, error=""):
    r = {"policy": policy, "drive": "traditional", "scenario": "realistic_random", "seed": seed, "error": error}
    if mrr is not None:
        r.update(mrr_mm3_s=mrr, cycle_time_s=cycle, violation_time_s=viol)
    return r


def _with_ratios(rows, true):
    """The rows with their ratio columns, as the runner fills them in per pass (eval.workers._case_rows)."""
    from types import SimpleNamespace

    from eval.workers import _case_rows
    job = SimpleNamespace(cases=SimpleNamespace(true_plant_references=("Oracle@true",) if true else ()), plots=False)
    out = []
    for seed in sorted({r["seed"] for r in rows}):
        out += _case_rows(job, ("traditional", "realistic_random", seed),
                          [(r, None) for r in rows if r["seed"] == seed], None)
    return out


def test_table_rates_against_the_true_plant_on_the_passes_it_can_cut():
    rows = {"nominal": [_row("Oracle", 0, 100.0), _row("Oracle", 1, 200.0),
                        _row("C", 0, 90.0, viol=0.1), _row("C", 1, 190.0)],
            "k_f_scale=1.15": [_row("Oracle", 0, 80.0), _row("Oracle@true", 0, 50.0, error="infeasible: S_min"),
                               _row("Oracle", 1, 150.0), _row("Oracle@true", 1, 160.0),
                               _row("FixedFeed@true", 1, 100.0), _row("C", 0, 40.0, viol=5.0),
                               _row("C", 1, 120.0, cycle=20.0, viol=0.2)]}
    rows = {case: _with_ratios(r, case != "nominal") for case, r in rows.items()}
    text = mismatch_table(rows, "python -m eval.mismatch --out x --drive traditional")
    assert text.splitlines()[0] == "<!-- python -m eval.mismatch --out x --drive traditional -->"
    lines = [ln for ln in text.splitlines() if ln.startswith("| C |")]
    assert lines[0] == "| C | nominal | 2 | 0 | 0.925 | 0.500 | s0: 0.900 | s0: 1.000 |"
    # seed 0 cannot be cut on the true plant: left out; seed 1 against Oracle@true (160), not Oracle (150)
    assert lines[1] == "| C | k_f_scale=1.15 | 1 | 1 | 0.750 | 1.000 | s1: 0.750 | s1: 1.000 |"
    assert not any(ln.startswith(("| Oracle", "| FixedFeed")) for ln in text.splitlines())


def test_a_short_matrix_runs_resumes_and_reports(tmp_path, capsys):
    argv = ["--out", str(tmp_path / "m"), "--drive", "dual", "--seeds", "0", "--cases", "nominal", "k_f_scale=0.85",
            "--baselines", "FilterMPC", "--filter", "0.98", "--filter-state", "model", "--no-progress",
            "--md", str(tmp_path / "t.md")]
    import eval.mismatch as M
    old = M.run_mismatch
    M.run_mismatch = lambda *a, **k: old(*a, **{**k, "length_mm": 8.0})
    try:
        assert main(argv) == 0
        first = (tmp_path / "t.md").read_text()
        assert main(argv) == 0                       # resumed: nothing left to run, the same table
    finally:
        M.run_mismatch = old
    assert (tmp_path / "t.md").read_text() == first == (tmp_path / "m" / "mismatch.md").read_text()
    body = [ln for ln in first.splitlines() if ln.startswith("| FilterMPC |")]
    assert [ln.split(" | ")[1] for ln in body] == ["nominal", "k_f_scale=0.85"]
    assert (tmp_path / "m" / "k_f_scale-0.85" / "compare.csv").is_file()
    assert main(argv[:-1] + [str(tmp_path / "no" / "t.md")]) == 2 and "--md" in capsys.readouterr().err
