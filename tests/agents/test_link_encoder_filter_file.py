"""The traditional task's filter for a cell with the optional link encoders
(``agents/filters/Traditional-Realistic-v2-link-encoders.yaml``): the shipped filter with the
encoder fit, the identified gear set and the floor, the one the results tables ran."""

from __future__ import annotations

import argparse
import dataclasses
import shlex
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import millenv  # noqa: F401
from agents import FilterConfig, PredictiveSafetyFilter, load_policy
from eval.suites import ENCODER_FIT, LINK_ENCODER_PARAMS

ROOT = Path(__file__).resolve().parents[2]
FILE = ROOT / "agents" / "filters" / "Traditional-Realistic-v2-link-encoders.yaml"
TASK = "millenv/RoboticMilling-Traditional-Realistic-v2"


def test_it_is_the_shipped_filter_with_the_fit_the_set_and_the_floor():
    cfg = FilterConfig.read(FILE)
    shipped = load_policy(TASK).filter_spec
    assert cfg == dataclasses.replace(shipped, link_source="encoder", **ENCODER_FIT, gear_scales=(0.85, 1.0, 1.15),
                                      gear_plausibility=0.01, request_floor=0.94)


@pytest.mark.parametrize("table", ["mismatch_traditional_encoders_fit.md",
                                   "mismatch_traditional_encoders_fit_recipe_seeds.md"])
def test_the_results_tables_ran_it_on_the_plant_with_encoders(table):
    first = (ROOT / "docs" / "results" / table).read_text().splitlines()[0]
    argv = shlex.split(first.removeprefix("<!-- ").removesuffix(" -->"))[3:]
    ap = argparse.ArgumentParser()
    FilterConfig.add_arguments(ap)
    ap.add_argument("--link-encoders", action="store_true")
    args, _ = ap.parse_known_args(argv)
    assert args.link_encoders and FilterConfig.from_args(args) == FilterConfig.read(FILE)


def test_it_runs_on_the_plant_with_encoders_and_is_refused_without():
    pol = load_policy(TASK)
    cfg = FilterConfig.read(FILE)
    with pytest.raises(ValueError, match="needs link encoders on the plant"):
        PredictiveSafetyFilter(pol, gym.make(TASK), cfg)
    env = pol.make_env(params=dict(LINK_ENCODER_PARAMS))
    filt = PredictiveSafetyFilter(pol, env, cfg)
    obs, _ = env.reset(seed=0)
    filt.new_episode()
    for _ in range(3):
        a, _ = filt.predict(obs)
        assert np.all(np.abs(a) <= 1.0)
        obs, *_ = env.step(a)
