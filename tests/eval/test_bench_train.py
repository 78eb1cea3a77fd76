"""eval.bench_train: the case syntax and one tiny timed run; eval.bench --concurrent."""

from __future__ import annotations

import pytest

from eval.bench_train import main, parse_case, run_case


def test_case_syntax():
    assert parse_case("dummy:1") == ("dummy", 1, 1)
    assert parse_case("subproc:2:3") == ("subproc", 2, 3)
    for bad in ("dummy", "gpu:1", "dummy:0", "dummy:1:0", "dummy:x:1", "dummy:1:2:3"):
        with pytest.raises(ValueError, match="VEC:THREADS"):
            parse_case(bad)
    assert main(["--case", "nope:1"]) == 2
    assert main(["--steps", "10"]) == 2


def test_two_concurrent_runs_report_each_and_the_sum():
    r = run_case("millenv/RoboticMilling-Traditional-v0", "dummy", 1, 2, 2048)
    assert len(r["steps_per_s_each"]) == 2 and all(v > 0 for v in r["steps_per_s_each"])
    assert r["steps_per_s"] == pytest.approx(sum(r["steps_per_s_each"]))


def test_bench_parallel_efficiency_runs_and_rejects_bad_input(capsys):
    from eval import bench
    r = bench.parallel_efficiency(2, 1, 0.05)
    assert r["alone"] > 0 and r["concurrent"] > 0
    assert r["efficiency"] == pytest.approx(r["concurrent"] / r["alone"])
    for bad in (["--concurrent", "1"], ["--concurrent", "2", "--repeats", "0"], ["--seconds", "0"]):
        with pytest.raises(SystemExit):
            bench.main(bad)
    assert "--concurrent must be in [2, 256]" in capsys.readouterr().err
