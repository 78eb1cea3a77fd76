"""eval.bench_env: it measures both interfaces, and its filter options are validated."""

from __future__ import annotations

import numpy as np
import pytest

V2 = "millenv/RoboticMilling-Traditional-MRR-v2"


def test_bench_env_measures_both_interfaces():
    from eval import bench_env
    rates = [bench_env.bench_interface(i, 0.05) for i in bench_env.INTERFACE_BENCH]
    assert all(r > 0 for r in rates) and V2 in bench_env.INTERFACE_BENCH


def test_bench_env_filter_horizon_is_validated():
    from eval import bench_env
    with pytest.raises(ValueError, match="--filter-horizon"):
        bench_env.main(["--filter", "--filter-horizon", "0", "--seconds", "0.01"])
    with pytest.raises(SystemExit):                  # argparse: not one of plant, model
        bench_env.main(["--filter", "--filter-state", "snapshot", "--seconds", "0.01"])
    with pytest.raises(ValueError, match="--filter-ensemble"):
        bench_env.main(["--filter", "--filter-ensemble", "0", "--seconds", "0.01"])
    res = bench_env.filter_cost(0.02, horizons=(0.2,), state_source="model", ensemble=2)
    assert 0.0 <= res[0.2]["constant S_max request interventions"] <= 1.0     # it ran (no timing asserted)


def test_bench_env_gear_scale_sets_are_validated_and_timed(capsys):
    from eval import bench_env
    for bad in (["0.3"], ["0.85,x"], ["0.9,0.9"], ["0.85,1.0@0.7"]):
        with pytest.raises(SystemExit):
            bench_env.main(["--filter-realistic", "--seconds", "0.01", "--filter-gear-scales", *bad])
        assert "--filter-gear-scales" in capsys.readouterr().err
    with pytest.warns(UserWarning, match="not reliable"):        # plausibility on the traditional task
        res = bench_env.realistic_filter_cost(0.02, ((), (0.85, 1.0)), plausibilities=(0.0, 0.01),
                                              request_floors=(None, 0.9))
    from agents import load_policy
    asked = {((), 0.0, None), ((), 0.0, 0.9), ((0.85, 1.0), 0.01, None), ((0.85, 1.0), 0.01, 0.9)}
    assert len(res) == 2                                          # it ran, each task also as shipped, first
    for tid, r in res.items():
        shipped = bench_env.shipped_key(load_policy(tid).filter_spec)
        assert set(r) == asked | {shipped} and next(iter(r)) == shipped
    for bad in ("0", "1.5", "x"):
        with pytest.raises(SystemExit):
            bench_env.main(["--filter-realistic", "--seconds", "0.01", "--filter-request-floor", bad])
        assert "--filter-request-floor" in capsys.readouterr().err


def test_bench_env_times_the_encoder_fit_and_refuses_it_without_encoders(capsys, monkeypatch):
    """``--link-fit`` runs the traditional task's filters with ENCODER_FIT on the plant with link
    encoders (each filter ran: its config has the fit); without ``--link-encoders`` it is refused."""
    from agents import PredictiveSafetyFilter
    from eval import bench_env
    from eval.suites import ENCODER_FIT
    with pytest.raises(SystemExit):
        bench_env.main(["--filter-realistic", "--seconds", "0.01", "--link-fit"])
    assert "--link-fit" in capsys.readouterr().err
    seen = []
    init = PredictiveSafetyFilter.__init__

    def spy(self, *a, **kw):
        init(self, *a, **kw)
        seen.append((self.env.drive, self.config))
    monkeypatch.setattr(PredictiveSafetyFilter, "__init__", spy)
    res = bench_env.realistic_filter_cost(0.02, link_encoders=True, link_fit=True)
    assert len(res) == 2 and all(np.isfinite(v) for r in res.values() for v in r.values())
    trad = [c for d, c in seen if d == "traditional"][1:]         # the first: the shipped controller, read
    assert trad and all(c.link_source == "encoder" and c.link_window_ms == ENCODER_FIT["link_window_ms"]
                        and c.link_speed_gain == ENCODER_FIT["link_speed_gain"]
                        and c.link_gain == ENCODER_FIT["link_gain"] for c in trad)
    assert all(c.link_window_ms == 0 for d, c in seen if d == "dual")
