"""The shipped benchmark (docs/results/benchmark.{md,json}): every learning task, the reference
methods over >= 3 seeds, and a Markdown that is the unedited rendering of its JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from eval import benchmark as B
from millenv.tasks import learning_ids

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"


@pytest.fixture(scope="module")
def result() -> dict:
    return json.loads((RESULTS / "benchmark.json").read_text(encoding="utf-8"))


def test_benchmark_json_lists_every_learning_task_of_the_catalogue(result):
    assert sorted(result["tasks"]) == sorted(learning_ids())
    assert all(t["status"] == "evaluated" for t in result["tasks"].values())


def test_every_task_has_the_reference_methods_over_three_seeds_and_the_baselines(result):
    for tid, t in result["tasks"].items():
        for m in ("PPO", "SAC", "PPO-Lag"):
            cell = t["methods"][m]
            assert cell["runs"] >= 3 and cell["seeds"] == sorted(cell["seeds"]), (tid, m)
            assert cell["n_timesteps"] == 200000, (tid, m)
        assert {*B.REFERENCES} <= set(t["methods"])
        assert t["methods"]["FixedFeed"]["score"]["iqm"] == 0.0
        assert t["methods"]["Oracle"]["score"]["iqm"] == 1.0
        assert set(t["curves"]) == {"PPO", "SAC", "PPO-Lag"}, tid


def test_the_markdown_and_the_figures_are_the_rendering_of_the_json(result):
    md = (RESULTS / "benchmark.md").read_text(encoding="utf-8")
    assert md == B.markdown(result)
    assert md.splitlines()[0].startswith("<!-- python -m eval.benchmark logs/bench ")
    for t in result["tasks"].values():
        assert (RESULTS / t["profile"]).is_file() and (RESULTS / t["curves_plot"]).is_file()
