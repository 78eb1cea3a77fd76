"""No silent wrong result from eval.compare: resume keeps only rows made with the same settings,
two runs never share an output folder, and bad input (an output folder inside a file too) is
refused before any plan is made."""

from __future__ import annotations

import json
import os
import time

import pytest

from eval.compare import SETTINGS_FILE, CaseConfig, RunConfig, parse_mismatch, read_csv, run_compare

#: one FixedFeed pass on a short flat pass, quietly
TINY = dict(drives=["traditional"], scenarios=["flat_h0.5"], seeds=[0], baselines=["FixedFeed"])
QUIET = RunConfig(plots=False, progress=False)
RESUME = RunConfig(plots=False, progress=False, resume=True)


# ---- eval.compare --resume and the output folder -----------------------------------------------

def test_resume_recomputes_rows_made_with_other_settings(tmp_path, capsys):
    out = tmp_path / "cmp"
    rows = run_compare(out, cases=CaseConfig(length_mm=5.0, **TINY), run=QUIET)
    assert json.loads((out / SETTINGS_FILE).read_text())["length_mm"] == 5.0
    stamp = os.stat(out / "compare.csv").st_mtime_ns
    time.sleep(0.01)
    same = run_compare(out, cases=CaseConfig(length_mm=5.0, **TINY), run=RESUME)
    assert os.stat(out / "compare.csv").st_mtime_ns == stamp                       # nothing ran again
    assert [r["mrr_mm3_s"] for r in same] == pytest.approx([r["mrr_mm3_s"] for r in rows], rel=1e-5)
    longer = run_compare(out, cases=CaseConfig(length_mm=7.0, **TINY), run=RESUME)
    assert "other settings (length_mm)" in capsys.readouterr().err
    assert longer[0]["cycle_time_s"] > rows[0]["cycle_time_s"]                    # made again at 7 mm
    assert read_csv(out / "compare.csv")[0]["cycle_time_s"] == pytest.approx(longer[0]["cycle_time_s"], rel=1e-4)
    start = run_compare(out, cases=CaseConfig(length_mm=7.0, fixed_start="env", **TINY), run=RESUME)
    assert "fixed_start" in capsys.readouterr().err and start[0]["cycle_time_s"] != longer[0]["cycle_time_s"]


def test_resume_recomputes_when_a_models_file_changed(tmp_path, capsys):
    import shutil

    from agents.sb3 import shipped_policy_path
    a = shipped_policy_path("millenv/RoboticMilling-Traditional-MRR-v2")
    mine = tmp_path / "pol.zip"
    for f in (a, a.with_suffix(".json"), a.with_name(a.stem + "_vecnormalize.pkl")):
        shutil.copy(f, tmp_path / f.name.replace(a.stem, "pol"))
    cases = CaseConfig(**dict(TINY, baselines=[], length_mm=3.0))
    run_compare(tmp_path / "c", [f"P={mine}@traditional"], cases=cases, run=QUIET)
    mine.write_bytes(mine.read_bytes() + b"\0")           # another model under the same name and path
    run_compare(tmp_path / "c", [f"P={mine}@traditional"], cases=cases, run=RESUME)
    assert "other settings (models)" in capsys.readouterr().err


def test_two_runs_into_one_folder_are_refused(tmp_path):
    from eval.compare import _lock_out_dir
    out = tmp_path / "cmp"
    out.mkdir()
    held = _lock_out_dir(out)
    try:
        with pytest.raises(ValueError, match="another eval.compare run is writing to this folder"):
            run_compare(out, cases=CaseConfig(length_mm=3.0, **TINY), run=QUIET)
    finally:
        held.close()
    run_compare(out, cases=CaseConfig(length_mm=3.0, **TINY), run=QUIET)              # free again
    assert not list(out.glob(".compare*"))


# ---- bad input, before any work ------------------------------------------------------------

def test_mismatch_out_of_range_and_repeated_keys_are_refused_naming_mismatch():
    with pytest.raises(ValueError, match=r"--mismatch: .*k_f_scale.*11"):
        parse_mismatch(["k_f_scale=11"])
    with pytest.raises(ValueError, match="k_f_scale is given twice"):
        parse_mismatch(["k_f_scale=1.15", "k_f_scale=0.85"])
    assert parse_mismatch(["k_f_scale=1.15"]) == {"k_f_scale": 1.15}


def test_a_mismatch_is_refused_before_the_first_plan(tmp_path):
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="--mismatch"):
        run_compare(tmp_path / "c", cases=CaseConfig(mismatch=["gear_stiffness_scale=0.01"],
                                                     **dict(TINY, baselines=["Oracle"])), run=QUIET)
    assert not (tmp_path / "c").exists() and time.perf_counter() - t0 < 30


def test_an_unusable_oracle_cache_is_refused_before_the_first_plan(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="--oracle-cache"):
        run_compare(tmp_path / "c", cases=CaseConfig(**dict(TINY, baselines=["Oracle"])),
                    run=RunConfig(oracle_cache=blocker / "cache", plots=False, progress=False))
    assert time.perf_counter() - t0 < 30 and not list((tmp_path / "c").glob("compare.*"))


def test_out_dir_inside_a_file_fails_before_any_work(tmp_path, capsys, monkeypatch):
    import pytest

    from eval import reproduce
    from eval.compare import RunConfig, run_compare
    f = tmp_path / "a_file"
    f.write_text("x")

    def no_grid(*a, **k):
        raise AssertionError("the grid ran before --out was checked")
    monkeypatch.setattr(reproduce, "run_grid", no_grid)
    with pytest.raises(SystemExit):
        reproduce.main(["--out", str(f / "sub"), "--no-progress"])
    assert "a_file exists and is not a directory" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not a directory"):
        run_compare(f / "sub", run=RunConfig(progress=False))
