"""The refactors of 0.3 leave behaviour bit for bit: the shipped policies' first steps and the
rows of ``eval.compare --quick`` equal those recorded on the commit before them (e85ec9e)."""

from __future__ import annotations

import csv
import json

import pytest

from tests.golden import CASES, GOLDEN, rollout

QUICK = GOLDEN.parent / "golden_compare_quick.csv"


@pytest.mark.parametrize("task_id", list(CASES))
def test_shipped_policy_first_steps_are_bit_identical(task_id):
    ref = json.loads(GOLDEN.read_text())["rollouts"][task_id]
    got = rollout(task_id)
    assert len(ref["action"]) == 200
    for key in ("action", "feed_mm_s", "reward", "cost"):
        assert got[key] == ref[key], (task_id, key, next(i for i, (a, b) in enumerate(zip(got[key], ref[key]))
                                                         if a != b))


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
