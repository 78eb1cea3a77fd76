"""eval.afc_match: AdaptiveFeedPI with a scaled force reference, matched to a violation level."""

from __future__ import annotations

import pytest

from eval.afc_match import afc_suite, match_violation

CASES = [("step", 0)]
L = 30.0


def test_scaled_reference_removes_more_and_violates_more():
    base = afc_suite(1.0, "traditional", CASES, L)
    hot = afc_suite(1.6, "traditional", CASES, L)
    c = CASES[0]
    assert hot["mrr"][c] > 1.2 * base["mrr"][c]
    assert hot["violation_pct"] > base["violation_pct"]
    assert hot["violation_pct"] > 1.0            # 60 % more force than calibrated: clearly over


def test_match_violation_stays_at_or_below_the_target():
    hot = afc_suite(1.6, "traditional", CASES, L)["violation_pct"]
    target = 0.5 * hot
    scale, res = match_violation(target, "traditional", CASES, length_mm=L, scale_max=1.6, iterations=4)
    assert 1.0 <= scale < 1.6
    assert res["violation_pct"] <= target
    with pytest.raises(ValueError, match="target_pct"):
        match_violation(-1.0, "traditional", CASES, length_mm=L)
    with pytest.raises(ValueError, match="scale"):
        afc_suite(0.0, "traditional", CASES, L)


def test_match_violation_reuses_a_given_scale_one_run():
    base = {"mrr": {}, "violation_s": 1.0, "cycle_s": 10.0, "violation_pct": 10.0}
    scale, res = match_violation(1.0, "traditional", CASES, length_mm=L, base=base, scale_min=1.0)
    assert scale == 1.0 and res is base          # no suite was run: the given one already violates more


def test_match_violation_scales_the_reference_down_when_the_shipped_one_violates_more():
    base = {"mrr": {}, "violation_s": 1.0, "cycle_s": 10.0, "violation_pct": 10.0}
    scale, res = match_violation(1.0, "traditional", CASES, length_mm=L, base=base, scale_min=0.5, iterations=2)
    assert 0.5 <= scale < 1.0 and res is not base and res["violation_pct"] <= 1.0
    with pytest.raises(ValueError, match="scale_min"):
        match_violation(1.0, "traditional", CASES, length_mm=L, scale_min=0.0)
