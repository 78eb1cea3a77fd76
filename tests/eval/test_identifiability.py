"""The identifiability study (eval.identifiability): a coarse bank finds what the sensors show,
its table is what its results say, and bad input is refused before any simulation."""

import numpy as np
import pytest

from eval import identifiability as I

COARSE = (0.85, 1.0, 1.15)


@pytest.fixture(scope="module")
def traditional():
    cases = {k: I.CASES[k] for k in ("k_f 1.15", "gear 0.85")}
    return I.run_bank("traditional", 0, cases=cases, grid=COARSE, floors=(0.01,))


def test_the_material_scale_is_found_from_the_spindle_power_within_a_second(traditional):
    r = next(r for r in traditional if r.case == "k_f 1.15")
    # a prior's mean (1.0) is 0.15 off: the power alone must get within a quarter of that in 1 s
    assert r.error["spindle_power"]["k_f_scale"][0] < 0.04
    assert r.error["all"]["k_f_scale"][-1] < 0.01
    # the case moves the power far more than its noise
    assert r.signal["spindle_power"] > 10 * r.noise["spindle_power"]


def test_a_softer_gear_moves_the_traditional_readings_less_than_a_harder_material(traditional):
    gear = next(r for r in traditional if r.case == "gear 0.85")
    kf = next(r for r in traditional if r.case == "k_f 1.15")
    assert 0.0 < gear.signal["spindle_power"] < kf.signal["spindle_power"]
    assert set(gear.error) == {"spindle_power", "motor_current", "motor_encoder", "all"}   # no link encoder


def test_the_table_lists_every_row_with_its_command(traditional):
    md = I.markdown(traditional, "python -m eval.identifiability --seeds 0")
    assert md.splitlines()[0] == "<!-- python -m eval.identifiability --seeds 0 -->"
    rows = [ln for ln in md.splitlines() if ln.startswith("| traditional | k_f 1.15 | `k_f_scale` | spindle_power")]
    e = traditional[0].error["spindle_power"]["k_f_scale"] if traditional[0].case == "k_f 1.15" \
        else traditional[1].error["spindle_power"]["k_f_scale"]
    assert rows and rows[0].endswith(" | ".join(f"{v:.3f} ({v:.3f})" for v in e) + " |")


def test_the_feed_schedule_holds_within_its_range():
    f = I.feed_schedule(np.random.default_rng(0), 400, 2.333)
    assert f.shape == (400,) and f.min() >= 2.333 and f.max() <= 2 * 2.333
    assert len(np.unique(f)) < 100          # holds of 5-20 intervals, not a new feed each interval


@pytest.mark.parametrize("kw, name", [({"drive": "hexapod"}, "drive"), ({"seed": -1}, "seed"),
                                      ({"duration_s": 5.0}, "duration_s")])
def test_bad_input_is_refused_naming_it(kw, name):
    args = {"drive": "traditional", "seed": 0, **kw}
    with pytest.raises(ValueError, match=name):
        I.run_bank(args.pop("drive"), args.pop("seed"), **args)


def test_the_cli_refuses_a_short_schedule(capsys):
    with pytest.raises(SystemExit):
        I.main(["--duration-s", "3", "--out", "/nonexistent/never"])
    assert "duration_s" in capsys.readouterr().err


def test_a_grid_without_the_nominal_plant_is_refused():
    with pytest.raises(ValueError, match="grid"):
        I.run_bank("dual", 0, grid=(0.9, 1.1))
