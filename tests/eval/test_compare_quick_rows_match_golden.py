"""The rows of ``eval.compare --quick`` equal, bit for bit, those recorded in
``tests/data/golden_compare_quick.csv`` (recorded on e85ec9e)."""

from __future__ import annotations

import csv

import pytest

from tests.golden import GOLDEN

QUICK = GOLDEN.parent / "golden_compare_quick.csv"


def _rows(path) -> list[dict]:
    with open(path, newline="") as f:
        lines = [ln for ln in f if not ln.startswith("#")]
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(lines)]


@pytest.mark.slow
def test_compare_quick_rows_are_bit_identical(tmp_path):
    from eval.compare import main
    out = tmp_path / "quick"
    assert main(["--quick", "--out", str(out), "--no-plots", "--no-progress", "--workers", "1",
                 "--model", "agents/policies/Traditional-MRR-v2.zip"]) == 0
    ref, got = _rows(QUICK), _rows(out / "compare.csv")
    assert [(r["policy"], r["drive"], r["scenario"], r["seed"]) for r in got] == \
           [(r["policy"], r["drive"], r["scenario"], r["seed"]) for r in ref]
    for a, b in zip(got, ref):
        assert a == b, (a, b)
