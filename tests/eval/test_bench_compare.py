"""eval.bench_compare: a serial/parallel pair on a tiny suite, and its bad input.

A real pair takes half a minute and more (two ``python -m eval.compare`` processes, one of them
starting Ray), so the default suite replaces the processes by a stand-in that writes the CSV a
finished run leaves; the real pair runs with ``-m slow``, and that Ray workers give the serial
rows is tested in test_compare.py (``test_compare_parallel_equals_serial_and_resumes``).
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from eval import bench_compare


def _stand_in(monkeypatch, walls: list[float], passes: dict[str, list[float]], policies: dict[str, list[str]]):
    """Replace the compare processes and the clock; the commands run are appended to the list returned."""
    cmds = []

    def fake_run(cmd, **kw):
        cmds.append(cmd)
        tag = "parallel" if "--workers" in cmd else "serial"
        out = Path(cmd[cmd.index("--out") + 1])
        out.mkdir(parents=True)
        with open(out / "compare.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=["policy", "scenario", "mrr_mm3_s", "wall_time_s"])
            w.writeheader()
            for p, t in zip(policies[tag], passes[tag]):
                w.writerow({"policy": p, "scenario": "step", "mrr_mm3_s": 12.5, "wall_time_s": t})
        return subprocess.CompletedProcess(cmd, 0, "", "")

    clock = iter(walls)
    monkeypatch.setattr(bench_compare.subprocess, "run", fake_run)
    monkeypatch.setattr(bench_compare, "time", SimpleNamespace(perf_counter=lambda: next(clock)))
    return cmds


def test_bench_compare_pair_runs_serial_then_workers_and_reports_it(monkeypatch, capsys):
    same = {"serial": ["FixedFeed", "AdaptiveFeedPI"], "parallel": ["FixedFeed", "AdaptiveFeedPI"]}
    cmds = _stand_in(monkeypatch, [0.0, 10.0, 10.0, 16.0], {"serial": [1.0, 2.0], "parallel": [1.5, 3.0]}, same)
    args = ["--drives", "traditional", "--scenarios", "step", "--no-plots"]
    assert bench_compare.main(args) == 0
    out = capsys.readouterr().out
    assert out.strip().splitlines()[-1].split() == ["1", "10.0", "6.0", "0.600", "1.50", "2", "yes"]
    assert "eval.compare serial vs --workers 2: --drives traditional --scenarios step --no-plots" in out
    serial, parallel = cmds
    assert serial[:3] == [sys.executable, "-m", "eval.compare"] and serial[5:] == ["--no-progress", *args]
    assert parallel[:3] == serial[:3] and parallel[5:] == ["--no-progress", *args, "--workers", "2"]
    # each side in its own folder of a temporary directory that is gone afterwards
    assert serial[3] == "--out" and parallel[3] == "--out"
    s_dir, p_dir = Path(serial[4]), Path(parallel[4])
    assert s_dir != p_dir and s_dir.parent == p_dir.parent and not s_dir.parent.exists()


def test_bench_compare_pairs_workers_and_the_main_jobs_suite(monkeypatch, capsys):
    """--pairs K times K pairs, --workers N reaches the parallel side, no compare arguments: the
    main job's comparison; rows that differ are reported (NO) and fail the run."""
    cmds = _stand_in(monkeypatch, [0.0, 4.0, 4.0, 6.0, 6.0, 10.0, 10.0, 12.0],
                     {"serial": [1.0, 1.0], "parallel": [1.0, 1.0]},
                     {"serial": ["Oracle", "PPO"], "parallel": ["Oracle", "PPO+filter"]})
    assert bench_compare.main(["--pairs", "2", "--workers", "3"]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert [x.split()[0] for x in lines[-2:]] == ["1", "2"] and all(x.split()[-1] == "NO" for x in lines[-2:])
    assert lines[-2].split()[1:4] == ["4.0", "2.0", "0.500"]
    assert len(cmds) == 4
    assert [c[c.index("--workers") + 1] if "--workers" in c else None for c in cmds] == [None, "3", None, "3"]
    assert all(c[5:6 + len(bench_compare.MAIN_JOB_ARGS)] == ["--no-progress", *bench_compare.MAIN_JOB_ARGS]
               for c in cmds)


@pytest.mark.slow            # the real pair; the two tests above are its default-suite cases
@pytest.mark.xdist_group("ray")      # its parallel side is a compare on a private Ray instance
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
