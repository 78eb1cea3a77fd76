"""The Oracle's plan cache: a damaged or tampered plan is recomputed with a warning, an intact one is
used without one."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from agents import oracle as O

SHORT = {"drive": "traditional", "task": {"length_mm": 6.0, "depth_mm": 0.5}}


@pytest.fixture()
def planned(tmp_path):
    O._CACHE.clear()
    plan = O.oracle_schedule(SHORT, "flat", cache_dir=tmp_path, iterations=3, verify_rounds=1, polish_rounds=0)
    (path,) = tmp_path.glob("oracle_*.json")
    return plan, path


@pytest.mark.parametrize("damage", ["nan_feeds", "feeds_beyond_s_max", "halved_feeds", "null", "list", "empty_dict",
                                    "missing_key", "bool_as_number"])
def test_a_tampered_cached_plan_is_recomputed_with_a_warning(planned, damage):
    plan, path = planned
    good = json.loads(path.read_text())
    bad = dict(good)
    if damage == "nan_feeds":
        bad["feed_mm_s"] = [float("nan")] * len(good["feed_mm_s"])
    elif damage == "feeds_beyond_s_max":
        bad["feed_mm_s"] = [100 * f for f in good["feed_mm_s"]]
    elif damage == "halved_feeds":          # in range, but a schedule whose pass is not the one recorded
        bad["feed_mm_s"] = [0.5 * f for f in good["feed_mm_s"]]
        bad["method"] = "schedule"
    elif damage == "missing_key":
        bad.pop("mrr_mm3_s")
    elif damage == "bool_as_number":
        bad["peak_deviation_um"] = True
    text = {"null": "null", "list": "[]", "empty_dict": "{}"}.get(damage, json.dumps(bad))
    path.write_text(text)
    O._CACHE.clear()
    with pytest.warns(UserWarning, match="Oracle cache file .* (not a valid plan|unreadable)"):
        again = O.oracle_schedule(SHORT, "flat", cache_dir=path.parent, iterations=3, verify_rounds=1,
                                  polish_rounds=0)
    assert again["mrr_mm3_s"] == plan["mrr_mm3_s"]
    np.testing.assert_array_equal(again["feed_mm_s"], plan["feed_mm_s"])
    assert json.loads(path.read_text())["mrr_mm3_s"] == plan["mrr_mm3_s"]      # rewritten


def test_an_intact_cached_plan_is_used_without_a_warning(planned):
    plan, path = planned
    O._CACHE.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = O.oracle_schedule(SHORT, "flat", cache_dir=path.parent, iterations=3, verify_rounds=1,
                                  polish_rounds=0)
    assert again["simulations"] == plan["simulations"] and again["mrr_mm3_s"] == plan["mrr_mm3_s"]
