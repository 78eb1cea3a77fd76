"""eval.authority and eval.predictability: the feed's authority over the deviation grows with the
radial depth, the current traditional realistic task keeps the column's gear loaded, and what the
twin's state lacks (and the load observers give back) to predict the next interval's peak."""

from __future__ import annotations

import numpy as np
import pytest

import millenv  # noqa: F401
from millenv.envs import REALISTIC_TASKS, RETIRED_KWARGS

#: the retired v0 task (2-3 mm, where F_Y reverses inside the feed range) and the current one
TRAD_V0, TRAD_V2 = "millenv/RoboticMilling-Traditional-Realistic-v0", "millenv/RoboticMilling-Traditional-Realistic-v2"


def test_feed_authority_grows_with_the_radial_depth():
    """Realistic preset, traditional drive: at a finishing depth the feed barely moves the peak
    deviation (edge forces dominate); past a third of the diameter it multiplies it."""
    from eval.authority import grid
    rows = {(r["depth_mm"], r["feed_mm_s"]): r for r in grid("traditional", [1.0, 3.0], [2.333, 33.333],
                                                               length_mm=20.0)}
    shallow = rows[(1.0, 33.333)]["peak_um"] / rows[(1.0, 2.333)]["peak_um"]
    deep = rows[(3.0, 33.333)]["peak_um"] / rows[(3.0, 2.333)]["peak_um"]
    assert 0.8 < shallow < 1.1 and deep > 3.0
    assert rows[(3.0, 33.333)]["power_kw"] > rows[(3.0, 2.333)]["power_kw"]


def test_current_traditional_task_keeps_the_column_loaded_where_the_retired_one_reverses_it():
    """The column's gear carries no gravity load, only F_Y's.  On v0's depths F_Y changes sign
    inside the feed range (2.5 mm: -37 N at S_min, +26 N at 8 mm/s); on v1's it is positive at
    every feed, and the deepest cut at S_min stays within delta_ADM (471 of 500 um)."""
    from eval.authority import grid
    v0, v1 = RETIRED_KWARGS[TRAD_V0], REALISTIC_TASKS[TRAD_V2]
    lo, hi = v1["action"]["feed_min_mm_s"], v1["action"]["feed_max_mm_s"]
    rows = grid("traditional", list(v1["task"]["depth_range_mm"]), [lo, hi], length_mm=60.0)
    assert min(r["force_y_n"] for r in rows) > 30.0
    deep_slow = next(r for r in rows if r["depth_mm"] == v1["task"]["depth_range_mm"][1] and r["feed_mm_s"] == lo)
    assert deep_slow["peak_um"] < v1["task"]["admissible_deviation_um"]
    f0 = [r["force_y_n"] for r in grid("traditional", [v0["task"]["depth_mm"]], [lo, 8.0], length_mm=60.0)]
    assert f0[0] < -20.0 and f0[1] > 20.0


def test_the_link_state_is_what_a_traditional_drive_twin_lacks():
    """On the traditional drive's v0 task the next interval's peak |delta_T| is predictable
    from the plant's state, and it is the link angles and speeds (which no motor-side sensor
    gives) that the model-propagated twin lacks (measured, 60 mm, seed 0: rms 6.1 % model,
    2.4 % with every drive-side state, 0.9 % with the link too, 0.9 % with the whole state).
    On v1, where F_Y keeps the column's gear loaded, the model-propagated twin alone is off by
    1.5 %."""
    from eval.predictability import prediction_errors
    rms = {}
    for tid in (TRAD_V0, TRAD_V2):
        fy: list = []
        e = prediction_errors("traditional", 0, length_mm=60.0, force_out=fy,
                              **({"task": RETIRED_KWARGS[tid]} if tid == TRAD_V0 else {"task_id": tid}))
        assert len(fy) == len(e["plant"]) > 50
        rms[tid] = {k: float(np.sqrt(np.mean(v ** 2))) for k, v in e.items()}
    v0, v1 = rms[TRAD_V0], rms[TRAD_V2]
    assert v0["plant"] < 0.02 and v0["drive+link"] < 0.02 < 0.04 < v0["model"]
    assert v1["model"] < 0.03 < v0["model"] / 2
    with pytest.raises(ValueError, match="length_mm"):
        prediction_errors("traditional", 0, length_mm=5.0)
    with pytest.raises(ValueError, match="task_id .* not 'dual'"):
        prediction_errors("dual", 0, length_mm=60.0, task_id=TRAD_V2)
    from eval.predictability import main
    assert main(["--seeds", "-1"]) == 2 and main(["--length-mm", "5"]) == 2


def test_the_observed_state_predicts_the_traditional_task_better():
    """eval.predictability's ``observed`` set (measured + the link correction) predicts the next
    interval's peak with less error than ``measured`` alone on the traditional task, pooled over
    walks (measured: seeds 100-102, 2.26 % against 2.94 % rms; seeds 0-2, 2.35 % against 2.79 %;
    not on every walk: seed 3, 2.40 % against 2.24 %); it is absent on the dual drive."""
    from eval.predictability import prediction_errors
    per = [prediction_errors("traditional", s) for s in (0, 1, 2)]
    rms = {k: float(np.sqrt(np.mean(np.concatenate([p[k] for p in per]) ** 2))) for k in ("measured", "observed")}
    assert rms["observed"] < 0.92 * rms["measured"]
    assert "observed" not in prediction_errors("dual", 0, length_mm=40.0)
    with pytest.raises(ValueError, match="link_gain"):
        prediction_errors("traditional", 0, link_gain=1.5)


def test_the_link_encoder_state_predicts_the_traditional_task_better():
    """eval.predictability's ``encoder`` set (measured + the links moved toward the optional link
    encoders' reading) predicts the traditional task's next interval better than ``measured``
    (measured, 200 mm, seeds 0 / 1 / 2: rms 1.61 / 1.99 / 2.06 % against 2.53 / 3.00 / 2.80 %),
    and the encoders leave every other set's errors as they were (they feed no loop)."""
    from eval.predictability import main, prediction_errors
    e = prediction_errors("traditional", 0, link_encoders=True)
    rms = {k: float(np.sqrt(np.mean(v ** 2))) for k, v in e.items()}
    assert rms["encoder"] < 0.8 * rms["measured"] and rms["plant"] < rms["encoder"]
    short = prediction_errors("traditional", 0, length_mm=40.0)
    assert "encoder" not in short
    with_enc = prediction_errors("traditional", 0, length_mm=40.0, link_encoders=True)
    assert all(np.array_equal(short[k], with_enc[k]) for k in short)
    assert main(["--link-encoders", "--link-gain", "2"]) == 2


def test_a_fit_to_the_link_encoders_log_predicts_better_than_their_last_reading():
    """``encoder-fit`` (a 30 ms line through the encoders' log less the twin's links, gains 0.6
    and 0.6) predicts the traditional task's next interval better than ``encoder`` (the last
    reading, g = 0.4) on each seed (measured, 200 mm, seeds 0 / 1 / 2: rms 1.35 / 1.35 / 1.48 %
    against 1.61 / 1.99 / 2.06 %), though not as well as the plant's whole state; bad fit settings are
    refused before any work."""
    from eval.predictability import main, prediction_errors
    e = prediction_errors("traditional", 1, link_encoders=True)
    rms = {k: float(np.sqrt(np.mean(v ** 2))) for k, v in e.items()}
    assert rms["encoder-fit"] < 0.8 * rms["encoder"] and rms["plant"] < rms["encoder-fit"]
    assert main(["--link-encoders", "--link-window-ms", "0"]) == 2
    assert main(["--link-encoders", "--link-speed-gain", "-0.1"]) == 2
