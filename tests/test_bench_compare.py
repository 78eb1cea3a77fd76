"""eval.bench_compare: a serial/parallel pair on a tiny suite, and its bad input."""

from __future__ import annotations

from eval import bench_compare


def test_bench_compare_times_a_pair_with_identical_rows(capsys):
    rc = bench_compare.main(["--drives", "traditional", "--scenarios", "flat_h0.5", "step", "--length-mm", "6",
                             "--baselines", "FixedFeed", "AdaptiveFeedPI", "--no-plots"])
    out = capsys.readouterr().out
    assert rc == 0, out
    line = out.strip().splitlines()[-1].split()
    assert line[0] == "1" and line[-1] == "yes" and int(line[-2]) == 4      # 2 cases x 2 baselines
    serial, parallel, ratio = float(line[1]), float(line[2]), float(line[3])
    # the times print to 0.1 s and the ratio to 0.001: the ratio agrees with them within that rounding
    assert serial > 0 and parallel > 0
    assert abs(ratio - parallel / serial) <= parallel / serial * (0.05 / serial + 0.05 / parallel) + 5e-4


def test_bench_compare_rejects_bad_input(capsys):
    assert bench_compare.main(["--workers", "1"]) == 2
    assert "--workers must be in [2, 256], got 1" in capsys.readouterr().err
    assert bench_compare.main(["--pairs", "0"]) == 2
    assert "--pairs must be in [1, 20], got 0" in capsys.readouterr().err
    assert bench_compare.main(["--out", "x"]) == 2
    assert "--out is set by the benchmark" in capsys.readouterr().err
    # a compare that fails reports its error instead of a timing
    assert bench_compare.main(["--drives", "nowhere"]) == 1
    assert "failed" in capsys.readouterr().err
